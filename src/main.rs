//! The `phenoplan` binary: parse the command line, set up logging, call into the library.
#![forbid(unsafe_code)]

fn main() {}
