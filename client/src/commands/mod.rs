//! Subcommands of the `locus` binary that need more than a few lines.

pub mod lines;
pub mod sim;
