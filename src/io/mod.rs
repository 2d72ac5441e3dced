//! File plumbing every writer and reader shares: the checked binary container of weights and
//! checkpoints ([`container`]), writes that never leave a torn file ([`atomic`]), the
//! append-only logs ([`json_lines`]), imported networks' weights ([`safetensors`]) and raw
//! video for the page tests' fake camera ([`y4m`]).

pub mod atomic;
pub mod container;
pub mod json_lines;
pub mod safetensors;
pub mod y4m;
