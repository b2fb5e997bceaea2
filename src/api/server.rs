//! The HTTP/1.1 server the API runs on: one task per connection on hyper's connection builder,
//! with the header read timeout ([`Limits::header_timeout`]: a request head not complete in
//! time, or an idle keep-alive connection, is closed), WebSocket upgrades and a graceful end
//! (no new connections, open ones finish their request). The request-level limits (URI and
//! header size, the body deadline) are the middleware's (`rejection.rs`).
//!
//! hyper answers a request it cannot parse itself, before any handler runs: 400 (a malformed
//! request line or header), 414 (a URI over 64 KiB), 431 (a head over its buffer or more than
//! 100 header fields), each with an empty body. [`ProblemIo`] gives those answers a problem
//! JSON body on their way out, so every refusal the station sends is problem JSON.

use std::convert::Infallible;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::task::{ready, Context, Poll};
use std::time::Duration;

use axum::extract::ConnectInfo;
use axum::http::Request;
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tower::ServiceExt;

use super::error::{ApiError, PROBLEM_JSON};

/// The server's timeouts (from `ApiOptions`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// A request head (request line and headers) must arrive within this long from its first
    /// byte, or from the end of the previous response on a kept-alive connection.
    pub header_timeout: Duration,
    /// A request body must arrive within this long from the end of its head (408 otherwise).
    pub body_timeout: Duration,
}

/// Request heads must be complete within this long.
pub const HEADER_TIMEOUT: Duration = Duration::from_secs(10);
/// Request bodies must be complete within this long.
pub const BODY_TIMEOUT: Duration = Duration::from_secs(10);

impl Default for Limits {
    fn default() -> Self {
        Self {
            header_timeout: HEADER_TIMEOUT,
            body_timeout: BODY_TIMEOUT,
        }
    }
}

/// Serves `router` on `listener` until `shutdown` resolves, then waits for the open
/// connections to finish their requests.
pub(crate) async fn serve(
    listener: TcpListener,
    router: Router,
    limits: Limits,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> io::Result<()> {
    let (closing, closed) = watch::channel(false);
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    let router = router.clone();
                    let closed = closed.clone();
                    tokio::spawn(connection(stream, peer, router, limits, closed));
                }
                Err(e) => {
                    // out of file descriptors and the like: wait for connections to end
                    tracing::warn!(error = %e, "api: accept failed");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            () = &mut shutdown => break,
        }
    }
    drop(listener);
    let _ = closing.send(true);
    drop(closed);
    // every connection task holds a receiver: this resolves when the last one has ended
    closing.closed().await;
    Ok(())
}

/// One connection: hyper's HTTP/1.1 state machine with upgrades, ended gracefully on
/// shutdown.
async fn connection(
    stream: TcpStream,
    peer: SocketAddr,
    router: Router,
    limits: Limits,
    mut closed: watch::Receiver<bool>,
) {
    let _ = stream.set_nodelay(true);
    let service = hyper::service::service_fn(move |mut req: Request<Incoming>| {
        req.extensions_mut().insert(ConnectInfo(peer));
        let router = router.clone();
        async move { Ok::<_, Infallible>(router.oneshot(req).await.unwrap_or_else(|e| match e {})) }
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout);
    let conn = builder
        .serve_connection(TokioIo::new(ProblemIo::new(stream)), service)
        .with_upgrades();
    let mut conn = std::pin::pin!(conn);
    let ended = tokio::select! {
        r = conn.as_mut() => r,
        () = async {
            // the guard `wait_for` answers with is dropped here, not held across the await below
            let _ = closed.wait_for(|c| *c).await;
        } => {
            conn.as_mut().graceful_shutdown();
            conn.await
        }
    };
    if let Err(e) = ended {
        tracing::debug!(%peer, error = %e, "api: connection ended");
    }
}

/// A connection's socket, with hyper's own bodyless refusals (400, 414, 431) rewritten into
/// problem JSON as they are written. The handlers never send an error without a body (the
/// middleware turns every one into problem JSON), so a bodyless 400, 414 or 431 head is
/// hyper's.
pub(crate) struct ProblemIo<T> {
    inner: T,
    /// Bytes of a rewritten answer not yet written, and how many of them were.
    out: Vec<u8>,
    sent: usize,
}

impl<T> ProblemIo<T> {
    pub(crate) fn new(inner: T) -> Self {
        Self {
            inner,
            out: Vec::new(),
            sent: 0,
        }
    }
}

impl<T: AsyncWrite + Unpin> ProblemIo<T> {
    /// Writes what is left of a rewritten answer.
    fn drain(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        while self.sent < self.out.len() {
            let n = ready!(Pin::new(&mut self.inner).poll_write(cx, &self.out[self.sent..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            self.sent += n;
        }
        self.out.clear();
        self.sent = 0;
        Poll::Ready(Ok(()))
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for ProblemIo<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for ProblemIo<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        ready!(self.drain(cx))?;
        match rewrite(buf) {
            Some(answer) => {
                self.out = answer;
                // written now or by the next write, flush or shutdown
                if let Poll::Ready(Err(e)) = self.drain(cx) {
                    return Poll::Ready(Err(e));
                }
                Poll::Ready(Ok(buf.len()))
            }
            None => Pin::new(&mut self.inner).poll_write(cx, buf),
        }
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        ready!(self.drain(cx))?;
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        ready!(self.drain(cx))?;
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// The problem hyper's refusal with this status stands for.
fn parse_refusal(status: u16) -> Option<ApiError> {
    Some(match status {
        400 => ApiError::BadRequest(
            "the request is not valid HTTP/1.1: its request line or a header could not be parsed"
                .into(),
        ),
        414 => ApiError::UriTooLong(super::rejection::MAX_URI),
        431 => ApiError::HeadersTooLarge(
            "the request head is larger than the server's buffer or has more than 100 header fields"
                .into(),
        ),
        _ => return None,
    })
}

/// The problem JSON answer for `buf` if it is exactly one bodyless 400, 414 or 431 head.
fn rewrite(buf: &[u8]) -> Option<Vec<u8>> {
    let end = buf.windows(4).position(|w| w == b"\r\n\r\n")?;
    if end + 4 != buf.len() {
        return None;
    }
    let head = std::str::from_utf8(&buf[..end]).ok()?;
    let mut lines = head.split("\r\n");
    let status_line = lines.next()?;
    let code: u16 = status_line
        .strip_prefix("HTTP/1.1 ")?
        .get(..3)?
        .parse()
        .ok()?;
    let problem = parse_refusal(code)?;
    let headers: Vec<&str> = lines.collect();
    let named = |h: &str, name: &str| {
        h.split_once(':')
            .is_some_and(|(n, _)| n.trim().eq_ignore_ascii_case(name))
    };
    let bodyless = headers.iter().any(|h| {
        named(h, "content-length") && h.split_once(':').is_some_and(|(_, v)| v.trim() == "0")
    });
    if !bodyless || headers.iter().any(|h| named(h, "content-type")) {
        return None;
    }
    let body = serde_json::to_string(&problem.problem()).ok()?;
    let mut out = format!("{status_line}\r\n");
    for h in headers
        .iter()
        .filter(|h| !named(h, "content-length") && !named(h, "connection"))
    {
        out.push_str(h);
        out.push_str("\r\n");
    }
    out.push_str(&format!(
        "content-type: {PROBLEM_JSON}\r\nconnection: close\r\ncontent-length: {}\r\n\r\n{body}",
        body.len()
    ));
    Some(out.into_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hyper_refusals_get_a_problem_body() {
        let head = b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\ndate: Mon, 01 Jan 2024 00:00:00 GMT\r\n\r\n";
        let out = String::from_utf8(rewrite(head).unwrap()).unwrap();
        let (head, body) = out.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 431 "));
        assert!(head.contains("content-type: application/problem+json"));
        assert!(head.contains("date: Mon"));
        assert!(head.contains(&format!("content-length: {}", body.len())));
        let p: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(p["status"], 431);
        for code in [400, 414] {
            let h = format!("HTTP/1.1 {code} X\r\ncontent-length: 0\r\n\r\n");
            let out = String::from_utf8(rewrite(h.as_bytes()).unwrap()).unwrap();
            assert!(out.contains(&format!("\"status\":{code}")), "{out}");
        }
    }

    #[test]
    fn other_answers_pass_unchanged() {
        for head in [
            // the handlers' own refusals have a body
            &b"HTTP/1.1 400 Bad Request\r\ncontent-type: application/problem+json\r\ncontent-length: 10\r\n\r\n"[..],
            b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n",
            b"HTTP/1.1 404 Not Found\r\ncontent-length: 0\r\n\r\n",
            b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\n{\"x\":1}",
            b"HTTP/1.1 101 Switching Protocols\r\nupgrade: websocket\r\n\r\n",
            b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\n",
        ] {
            assert!(rewrite(head).is_none(), "{}", String::from_utf8_lossy(head));
        }
    }
}
