//! The accept side of the server: a cap on open connections, a handshake and an idle
//! timeout per connection, and an accept loop that never spins.
//!
//! A connection over `limits.max_connections` is accepted and closed at once (the
//! peer reads end-of-file), so clients fail fast instead of timing out; it counts in
//! `locus_rejected_requests_total` as `connection_limit`. An accept error such as
//! EMFILE (out of file descriptors) backs off exponentially instead of retrying in a
//! tight loop, and counts as `accept_failed`. A connection whose peer sends nothing
//! within `handshake_timeout_s` of connecting, or nothing for `idle_timeout_s`
//! afterwards, is closed; live HTTP/2 clients answer the server's keepalive pings,
//! so they are never idle.

use crate::config::Limits;
use crate::refusals::Refusals;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll, ready};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio::time::{Instant, Sleep};
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::CancellationToken;
use tonic::transport::server::{Connected, TcpConnectInfo};
use tracing::debug;

/// First and longest pause after a failed accept.
const ACCEPT_BACKOFF_MIN: Duration = Duration::from_millis(5);
const ACCEPT_BACKOFF_MAX: Duration = Duration::from_secs(1);

/// One accepted connection: it holds a slot of the connection cap until dropped and
/// fails its next read once the peer has been silent too long.
pub struct Connection {
    stream: TcpStream,
    info: TcpConnectInfo,
    _slot: OwnedSemaphorePermit,
    /// Set after the peer's first bytes: until then the handshake timeout runs.
    spoke: bool,
    idle_timeout: Duration,
    deadline: Pin<Box<Sleep>>,
}

impl Connected for Connection {
    type ConnectInfo = TcpConnectInfo;
    fn connect_info(&self) -> TcpConnectInfo {
        self.info.clone()
    }
}

impl AsyncRead for Connection {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(&mut self.stream).poll_read(cx, buf) {
            Poll::Ready(Ok(())) => {
                if buf.filled().len() > before {
                    self.spoke = true;
                    let next = Instant::now() + self.idle_timeout;
                    self.deadline.as_mut().reset(next);
                }
                Poll::Ready(Ok(()))
            }
            Poll::Ready(Err(e)) => Poll::Ready(Err(e)),
            Poll::Pending => {
                ready!(self.deadline.as_mut().poll(cx));
                let what = if self.spoke { "idle" } else { "handshake" };
                debug!(peer = ?self.info.remote_addr, "closing connection: {what} timeout");
                Poll::Ready(Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    format!("{what} timeout"),
                )))
            }
        }
    }
}

impl AsyncWrite for Connection {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

/// Whether an accept error is the process or system running out of something (file
/// descriptors, buffers, memory): retrying at once would spin, so back off.
fn is_resource_error(e: &io::Error) -> bool {
    // EMFILE, ENFILE, ENOBUFS, ENOMEM on Linux and the BSDs.
    matches!(e.raw_os_error(), Some(24 | 23 | 105 | 55 | 12))
}

/// The next pause after `previous` (doubling, within the bounds).
fn next_backoff(previous: Option<Duration>) -> Duration {
    previous.map_or(ACCEPT_BACKOFF_MIN, |d| (d * 2).min(ACCEPT_BACKOFF_MAX))
}

/// Accepts on `listener` until `stop` is cancelled, handing out at most
/// `limits.max_connections` open connections at once.
pub(crate) fn incoming(
    listener: TcpListener,
    limits: &Limits,
    refusals: Arc<Refusals>,
    stop: CancellationToken,
) -> ReceiverStream<io::Result<Connection>> {
    let (tx, rx) = mpsc::channel(16);
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let max = limits.max_connections;
    let handshake_timeout = limits.handshake_timeout();
    let idle_timeout = limits.idle_timeout();
    let local_addr = listener.local_addr().ok();
    tokio::spawn(async move {
        let mut backoff: Option<Duration> = None;
        loop {
            let accepted = tokio::select! {
                () = stop.cancelled() => break,
                () = tx.closed() => break,
                accepted = listener.accept() => accepted,
            };
            let (stream, peer): (TcpStream, SocketAddr) = match accepted {
                Ok(a) => {
                    backoff = None;
                    a
                }
                Err(e) if is_resource_error(&e) => {
                    let pause = next_backoff(backoff);
                    backoff = Some(pause);
                    crate::metrics::rejected("accept_failed");
                    refusals.connection_refused(None, &format!("accept failed: {e}"));
                    tokio::time::sleep(pause).await;
                    continue;
                }
                // A connection reset before it was accepted, and the like: next one.
                Err(e) => {
                    debug!(error = %e, "accept failed");
                    continue;
                }
            };
            let Ok(slot) = slots.clone().try_acquire_owned() else {
                crate::metrics::rejected("connection_limit");
                refusals
                    .connection_refused(Some(peer), &format!("{max} connections open, the limit"));
                drop(stream);
                continue;
            };
            let _ = stream.set_nodelay(true);
            let connection = Connection {
                stream,
                info: TcpConnectInfo {
                    local_addr,
                    remote_addr: Some(peer),
                },
                _slot: slot,
                spoke: false,
                idle_timeout,
                deadline: Box::pin(tokio::time::sleep(handshake_timeout)),
            };
            if tx.send(Ok(connection)).await.is_err() {
                break;
            }
        }
    });
    ReceiverStream::new(rx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accept_backoff_doubles_up_to_a_second() {
        let mut d = None;
        let mut seen = Vec::new();
        for _ in 0..12 {
            let next = next_backoff(d);
            seen.push(next);
            d = Some(next);
        }
        assert_eq!(seen[0], ACCEPT_BACKOFF_MIN);
        assert_eq!(seen[1], ACCEPT_BACKOFF_MIN * 2);
        assert_eq!(*seen.last().unwrap(), ACCEPT_BACKOFF_MAX);
        assert!(is_resource_error(&io::Error::from_raw_os_error(24)));
        assert!(!is_resource_error(&io::Error::from(
            io::ErrorKind::ConnectionAborted
        )));
    }
}
