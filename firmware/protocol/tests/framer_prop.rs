//! Property tests of the line framer: arbitrary input never panics, and lines split at any
//! point reassemble.

use proptest::prelude::*;
use swarmlab_protocol::{
    decode, encode_line, Drive, FrameError, LineFramer, StationToRobot, MAX_LINE,
};

fn collect(framer: &mut LineFramer, chunks: &[Vec<u8>]) -> Vec<Result<String, FrameError>> {
    let mut out = Vec::new();
    for c in chunks {
        framer.feed(c, |e| out.push(e.map(str::to_owned)));
    }
    out
}

proptest! {
    #[test]
    fn arbitrary_chunks_never_panic(chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..600), 0..12)) {
        let mut framer: LineFramer = LineFramer::new();
        for line in collect(&mut framer, &chunks).into_iter().flatten() {
            prop_assert!(line.len() <= MAX_LINE);
            prop_assert!(!line.contains('\n'));
            let _ = decode::<StationToRobot>(line.as_bytes());
        }
        prop_assert!(framer.pending() <= MAX_LINE);
    }

    #[test]
    fn lines_split_anywhere_reassemble(
        seqs in proptest::collection::vec(any::<u32>(), 1..20),
        cuts in proptest::collection::vec(any::<prop::sample::Index>(), 0..30),
        crlf in any::<bool>(),
    ) {
        let mut stream = Vec::new();
        let mut sent = Vec::new();
        for (i, s) in seqs.iter().enumerate() {
            let msg = StationToRobot::Drive(Drive { epoch: 0, seq: *s, v_m_s: i as f32 * 0.01, omega_rad_s: -0.5, wheel_rad_s: [1.0, 2.0] });
            let mut line = encode_line(&msg).unwrap().to_vec();
            if crlf {
                line.insert(line.len() - 1, b'\r');
            }
            stream.extend_from_slice(&line);
            sent.push(msg);
        }
        let mut points: Vec<usize> = cuts.iter().map(|c| c.index(stream.len() + 1)).collect();
        points.push(0);
        points.push(stream.len());
        points.sort_unstable();
        let chunks: Vec<Vec<u8>> = points.windows(2).map(|w| stream[w[0]..w[1]].to_vec()).collect();
        let mut framer: LineFramer = LineFramer::new();
        let got: Vec<StationToRobot> = collect(&mut framer, &chunks)
            .into_iter()
            .map(|e| decode(e.unwrap().as_bytes()).unwrap())
            .collect();
        prop_assert_eq!(got, sent);
        prop_assert_eq!(framer.pending(), 0);
    }

    #[test]
    fn garbage_then_valid_line_resynchronises(garbage in proptest::collection::vec(any::<u8>(), 0..3000)) {
        let mut framer: LineFramer = LineFramer::new();
        let mut stream = garbage.clone();
        stream.push(b'\n');
        stream.extend_from_slice(b"{\"type\":\"stop\"}\n");
        let events = collect(&mut framer, &[stream]);
        let last = events.last().cloned();
        prop_assert_eq!(last, Some(Ok("{\"type\":\"stop\"}".to_owned())));
    }
}
