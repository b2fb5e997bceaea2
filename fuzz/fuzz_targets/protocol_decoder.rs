//! Fuzz target: the station-side robot protocol decoder and line framer on arbitrary bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use swarmlab_protocol::codec::std_json::from_line;
use swarmlab_protocol::{decode, LineFramer, RobotToStation};

fuzz_target!(|bytes: &[u8]| {
    let _ = decode::<RobotToStation>(bytes);
    if let Ok(s) = std::str::from_utf8(bytes) {
        let _ = from_line::<RobotToStation>(s);
    }
    let mut framer: LineFramer = LineFramer::new();
    framer.feed(bytes, |ev| {
        if let Ok(line) = ev {
            let _ = from_line::<RobotToStation>(line);
        }
    });
});
