//! File plumbing every writer and reader shares: the checked binary container of weights and
//! checkpoints ([`container`]) and writes that never leave a torn file ([`atomic`]).

pub mod atomic;
pub mod container;
