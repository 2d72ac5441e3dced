//! Training: the paper's loss terms over batches of tasks.

pub mod loss;
