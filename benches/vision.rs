//! Benchmark: detection + pose estimation of one rendered 1600 x 1200 frame.
fn main() {}
