//! File plumbing every writer and reader shares: the checked binary container of weights and
//! checkpoints ([`container`]), writes that never leave a torn file ([`atomic`]) and the
//! append-only logs ([`json_lines`]).

pub mod atomic;
pub mod container;
pub mod json_lines;
