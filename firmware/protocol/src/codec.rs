//! Line framing and JSON encoding/decoding (serde-json-core; serde_json with feature `std`).
//!
//! Nothing here panics on any input: oversized lines, invalid UTF-8 and malformed JSON are
//! reported as typed errors and the framer resynchronises at the next newline.

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::common::ErrorCode;

/// Maximum length of one line in bytes, excluding the terminating `\n`.
pub const MAX_LINE: usize = 1024;

/// Size of the scratch buffer used to unescape JSON strings while decoding.
const UNESCAPE_BUF: usize = 256;

/// Framing errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// The line grew beyond the framer's capacity; its remainder up to the next newline is dropped.
    LineTooLong,
    /// The line is not valid UTF-8.
    InvalidUtf8,
}

/// Encoding and decoding errors.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CodecError {
    /// Line longer than [`MAX_LINE`].
    LineTooLong,
    /// Line is not valid UTF-8.
    InvalidUtf8,
    /// Not a valid message (bad JSON, unknown type, missing field, value out of range).
    Malformed(serde_json_core::de::Error),
    /// The output buffer is too small for the encoded message.
    BufferTooSmall,
}

impl From<FrameError> for CodecError {
    fn from(e: FrameError) -> Self {
        match e {
            FrameError::LineTooLong => CodecError::LineTooLong,
            FrameError::InvalidUtf8 => CodecError::InvalidUtf8,
        }
    }
}

impl CodecError {
    /// The protocol error code to report for this error.
    pub fn code(&self) -> ErrorCode {
        match self {
            CodecError::LineTooLong => ErrorCode::LineTooLong,
            CodecError::InvalidUtf8 => ErrorCode::InvalidUtf8,
            CodecError::Malformed(_) | CodecError::BufferTooSmall => ErrorCode::Malformed,
        }
    }
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FrameError::LineTooLong => write!(f, "line longer than {MAX_LINE} bytes"),
            FrameError::InvalidUtf8 => f.write_str("line is not valid UTF-8"),
        }
    }
}

impl core::fmt::Display for CodecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CodecError::LineTooLong => write!(f, "line longer than {MAX_LINE} bytes"),
            CodecError::InvalidUtf8 => f.write_str("line is not valid UTF-8"),
            CodecError::Malformed(e) => write!(f, "malformed message: {e}"),
            CodecError::BufferTooSmall => f.write_str("output buffer too small"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for FrameError {}
#[cfg(feature = "std")]
impl std::error::Error for CodecError {}

/// Splits a byte stream into lines of at most `N` bytes (default [`MAX_LINE`]).
///
/// Feed it whatever the socket returned with [`LineFramer::push`] in a loop, or with
/// [`LineFramer::feed`] and a callback. `\r\n` endings are accepted and empty lines skipped.
#[derive(Debug, Clone)]
pub struct LineFramer<const N: usize = MAX_LINE> {
    buf: [u8; N],
    len: usize,
    /// The previous `push` returned a line held in `buf`; clear it on the next call.
    complete: bool,
    /// An oversized line was reported; drop bytes until the next newline.
    discarding: bool,
}

impl<const N: usize> Default for LineFramer<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> LineFramer<N> {
    /// An empty framer.
    pub const fn new() -> Self {
        Self {
            buf: [0; N],
            len: 0,
            complete: false,
            discarding: false,
        }
    }

    /// Drops any partial line (call on reconnect).
    pub fn reset(&mut self) {
        self.len = 0;
        self.complete = false;
        self.discarding = false;
    }

    /// Bytes of the current partial line.
    pub fn pending(&self) -> usize {
        if self.complete {
            0
        } else {
            self.len
        }
    }

    /// Consumes bytes from `input` up to and including the first event (a complete line or an
    /// error). Returns how many bytes were consumed and the event, if any; call again with the
    /// rest of the input. A returned line is valid until the next call.
    pub fn push(&mut self, input: &[u8]) -> (usize, Option<Result<&str, FrameError>>) {
        if self.complete {
            self.len = 0;
            self.complete = false;
        }
        for (i, &b) in input.iter().enumerate() {
            if b == b'\n' {
                if self.discarding {
                    self.discarding = false;
                    self.len = 0;
                    continue;
                }
                let mut end = self.len;
                if end > 0 && self.buf[end - 1] == b'\r' {
                    end -= 1;
                }
                if end == 0 {
                    self.len = 0;
                    continue;
                }
                self.complete = true;
                let line =
                    core::str::from_utf8(&self.buf[..end]).map_err(|_| FrameError::InvalidUtf8);
                return (i + 1, Some(line));
            }
            if self.discarding {
                continue;
            }
            if self.len >= N {
                self.discarding = true;
                self.len = 0;
                return (i + 1, Some(Err(FrameError::LineTooLong)));
            }
            self.buf[self.len] = b;
            self.len += 1;
        }
        (input.len(), None)
    }

    /// Feeds all of `input`, calling `f` for every complete line or framing error.
    pub fn feed<F>(&mut self, mut input: &[u8], mut f: F)
    where
        F: FnMut(Result<&str, FrameError>),
    {
        while !input.is_empty() {
            let (used, event) = self.push(input);
            if let Some(event) = event {
                f(event);
            }
            input = input.get(used..).unwrap_or(&[]);
        }
    }
}

/// Encodes `msg` as one JSON line terminated by `\n` into `buf`; returns the bytes written.
pub fn encode<T: Serialize>(msg: &T, buf: &mut [u8]) -> Result<usize, CodecError> {
    let n = serde_json_core::to_slice(msg, buf).map_err(|_| CodecError::BufferTooSmall)?;
    if n > MAX_LINE {
        return Err(CodecError::LineTooLong);
    }
    let slot = buf.get_mut(n).ok_or(CodecError::BufferTooSmall)?;
    *slot = b'\n';
    Ok(n + 1)
}

/// A buffer able to hold any encoded line including its newline.
pub type LineBuf = heapless::Vec<u8, { MAX_LINE + 1 }>;

/// Encodes `msg` into a fresh [`LineBuf`] (JSON followed by `\n`).
pub fn encode_line<T: Serialize>(msg: &T) -> Result<LineBuf, CodecError> {
    let mut buf = [0u8; MAX_LINE + 1];
    let n = encode(msg, &mut buf)?;
    let mut out = LineBuf::new();
    out.extend_from_slice(buf.get(..n).ok_or(CodecError::BufferTooSmall)?)
        .map_err(|_| CodecError::BufferTooSmall)?;
    Ok(out)
}

fn trim_line(line: &[u8]) -> &[u8] {
    let mut end = line.len();
    while end > 0 && matches!(line[end - 1], b'\n' | b'\r' | b' ' | b'\t') {
        end -= 1;
    }
    &line[..end]
}

/// Decodes one line (with or without its trailing newline) into a message.
pub fn decode<T: DeserializeOwned>(line: &[u8]) -> Result<T, CodecError> {
    let line = trim_line(line);
    if line.len() > MAX_LINE {
        return Err(CodecError::LineTooLong);
    }
    if core::str::from_utf8(line).is_err() {
        return Err(CodecError::InvalidUtf8);
    }
    let mut scratch = [0u8; UNESCAPE_BUF];
    serde_json_core::from_slice_escaped::<T>(line, &mut scratch)
        .map(|(msg, _)| msg)
        .map_err(CodecError::Malformed)
}

/// serde_json helpers for hosts with an allocator (the station). They produce and accept the
/// same lines as [`encode`] and [`decode`].
#[cfg(feature = "std")]
pub mod std_json {
    use super::{trim_line, MAX_LINE};
    use serde::de::DeserializeOwned;
    use serde::Serialize;

    /// Errors of the serde_json helpers.
    #[derive(Debug)]
    pub enum StdCodecError {
        /// Line longer than [`MAX_LINE`].
        LineTooLong,
        /// Not valid JSON / not a valid message.
        Json(serde_json::Error),
    }

    impl core::fmt::Display for StdCodecError {
        fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
            match self {
                StdCodecError::LineTooLong => write!(f, "line longer than {MAX_LINE} bytes"),
                StdCodecError::Json(e) => write!(f, "malformed message: {e}"),
            }
        }
    }

    impl std::error::Error for StdCodecError {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            match self {
                StdCodecError::LineTooLong => None,
                StdCodecError::Json(e) => Some(e),
            }
        }
    }

    /// Encodes `msg` as a JSON line including the trailing `\n`.
    pub fn to_line<T: Serialize>(msg: &T) -> Result<String, StdCodecError> {
        let mut s = serde_json::to_string(msg).map_err(StdCodecError::Json)?;
        if s.len() > MAX_LINE {
            return Err(StdCodecError::LineTooLong);
        }
        s.push('\n');
        Ok(s)
    }

    /// Decodes one line (trailing newline optional).
    pub fn from_line<T: DeserializeOwned>(line: &str) -> Result<T, StdCodecError> {
        let line = trim_line(line.as_bytes());
        if line.len() > MAX_LINE {
            return Err(StdCodecError::LineTooLong);
        }
        serde_json::from_slice(line).map_err(StdCodecError::Json)
    }
}
