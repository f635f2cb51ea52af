//! `eelc`, the eel command line.
fn main() {}
