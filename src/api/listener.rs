//! A TCP listener that keeps at most N connections open: `accept` waits for a free slot, and
//! the slot is freed when the connection's stream is dropped. While every slot is busy, new
//! connections wait in a bounded room (not in the kernel's queue), and the next free slot
//! goes to the oldest that has sent its request ([`WAITING_ROOM`]). Every connection is registered
//! in a [`Registry`] first, which may refuse it or close idle ones to make room (see
//! [`super::crowd`]); while no slot is free, idle connections are closed as they qualify. Each connection's kernel send
//! buffer is capped, so a client that does not read shows up as back-pressure within a few
//! seconds (and is then handled as slow) instead of hiding megabytes in the kernel.

use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::crowd::{Admission, ConnInfo, Registry};

/// How often a full listener looks again for an idle connection to close.
const MAKE_ROOM_EVERY: Duration = Duration::from_millis(100);

/// Connections taken from the kernel while every slot is busy, at most this many. The room
/// keeps the kernel's accept queue drained, so a client that sends its request at once (a
/// health probe, an authenticated dashboard) is seen, and given the next free slot, ahead of
/// hundreds of idle sockets that connected before it; beyond it the oldest idle one is
/// closed (issue #21, item 4: a same-address flood kept health polls waiting in the kernel's
/// queue for over 15 s on a 2-core machine).
const WAITING_ROOM: usize = 64;
/// A full waiting room closes its oldest idle connection (one that has sent nothing) only
/// once it has waited this long; until then new connections stay in the kernel's queue. So
/// a flood that reconnects at once is closed at most `WAITING_ROOM` times per this interval,
/// instead of as fast as it can reconnect (135,000 times in 24 s in `rel4_exhaustion`).
const WAITING_IDLE: Duration = Duration::from_millis(250);

/// A connection in the waiting room.
struct Waiting {
    stream: TcpStream,
    addr: std::net::SocketAddr,
    since: std::time::Instant,
}

/// What the accept loop woke for.
enum Woke {
    Accepted(io::Result<(TcpStream, std::net::SocketAddr)>),
    Slot(OwnedSemaphorePermit),
    Tick,
}

/// See the module doc.
pub struct CappedListener {
    inner: TcpListener,
    slots: Arc<Semaphore>,
    open: Arc<AtomicU64>,
    send_buffer_bytes: Option<u32>,
    registry: Arc<Registry>,
    /// Oldest first ([`WAITING_ROOM`]).
    waiting: std::collections::VecDeque<Waiting>,
}

/// What the peer of a waiting connection has done, seen without waiting: sent bytes
/// (`Some(true)`), nothing yet (`Some(false)`), or closed or failed (`None`). Asked of the
/// socket itself (a non-blocking `MSG_PEEK` through a duplicate of its descriptor), not of
/// the runtime's readiness, which lags behind a request that has just arrived.
fn peer_state(stream: &TcpStream) -> Option<bool> {
    use std::os::fd::AsFd;
    let fd = stream.as_fd().try_clone_to_owned().ok()?;
    let dup = std::net::TcpStream::from(fd);
    let mut b = [0u8; 1];
    match dup.peek(&mut b) {
        Ok(0) => None,
        Ok(_) => Some(true),
        Err(e) if e.kind() == io::ErrorKind::WouldBlock => Some(false),
        Err(_) => None,
    }
}

impl CappedListener {
    /// `open` counts the connections currently open (for metrics); `registry` holds the
    /// per-address and crowding limits (its `max_connections` should be this one's).
    pub fn new(
        inner: TcpListener,
        max_connections: usize,
        open: Arc<AtomicU64>,
        registry: Arc<Registry>,
    ) -> Self {
        Self {
            inner,
            slots: Arc::new(Semaphore::new(max_connections.max(1))),
            open,
            send_buffer_bytes: None,
            registry,
            waiting: std::collections::VecDeque::new(),
        }
    }

    /// The waiting connection to serve next, out of the room: the oldest that has sent
    /// something, else the oldest. Closed ones are dropped on the way.
    fn next_waiting(&mut self) -> Option<Waiting> {
        let mut first_idle = None;
        let mut i = 0;
        while i < self.waiting.len() {
            match peer_state(&self.waiting[i].stream) {
                None => {
                    self.waiting.remove(i);
                    continue;
                }
                Some(true) => return self.waiting.remove(i),
                Some(false) => {
                    first_idle.get_or_insert(i);
                }
            }
            i += 1;
        }
        first_idle.and_then(|i| self.waiting.remove(i))
    }

    /// Whether the room has space, closing its oldest idle connection when the room is full
    /// and that one has waited [`WAITING_IDLE`] (closed ones go first).
    fn room(&mut self) -> bool {
        if self.waiting.len() < WAITING_ROOM {
            return true;
        }
        let mut i = 0;
        while i < self.waiting.len() {
            match peer_state(&self.waiting[i].stream) {
                None => {
                    self.waiting.remove(i);
                    return true;
                }
                Some(false) => {
                    if self.waiting[i].since.elapsed() < WAITING_IDLE {
                        // The oldest idle one is not old enough: nor is any after it.
                        return false;
                    }
                    if let Some(w) = self.waiting.remove(i) {
                        tracing::debug!(client = %w.addr, "waiting room full: closing an idle waiting connection");
                    }
                    return true;
                }
                Some(true) => i += 1,
            }
        }
        // Every waiting connection has sent a request: they are served as slots free.
        false
    }

    /// Registers `stream` (which may be refused: `None`) and gives it `slot`.
    fn open_with(
        &self,
        stream: TcpStream,
        addr: std::net::SocketAddr,
        slot: OwnedSemaphorePermit,
    ) -> Option<CappedStream> {
        let conn = match self.registry.admit(addr.ip()) {
            Admission::Admit(c) => c,
            Admission::Refuse => return None,
        };
        let _ = stream.set_nodelay(true);
        if let Some(b) = self.send_buffer_bytes {
            if let Err(e) = cap_send_buffer(&stream, b) {
                tracing::debug!(error = %e, "cannot cap the send buffer");
            }
        }
        self.open.fetch_add(1, Ordering::Relaxed);
        Some(CappedStream {
            stream,
            _slot: slot,
            open: self.open.clone(),
            conn,
            rewrite: None,
        })
    }

    /// Caps the kernel send buffer of every accepted connection (`SO_SNDBUF`).
    pub fn with_send_buffer(mut self, bytes: u32) -> Self {
        self.send_buffer_bytes = Some(bytes);
        self
    }
}

/// Sets `SO_SNDBUF` through a duplicate of the socket's descriptor (the option belongs to the
/// socket, so it holds after the duplicate is closed).
fn cap_send_buffer(stream: &TcpStream, bytes: u32) -> io::Result<()> {
    use std::os::fd::AsFd;
    let fd = stream.as_fd().try_clone_to_owned()?;
    let dup = tokio::net::TcpSocket::from_std_stream(std::net::TcpStream::from(fd));
    dup.set_send_buffer_size(bytes)
}

/// A connection holding its slot.
pub struct CappedStream {
    stream: TcpStream,
    _slot: OwnedSemaphorePermit,
    open: Arc<AtomicU64>,
    conn: Arc<ConnInfo>,
    /// A JSON error response being written in place of hyper's empty one (see
    /// [`json_for_hyper_error`]): the bytes, how many are written, and the length of the
    /// head hyper asked to write (reported as written once all of these are).
    rewrite: Option<(Vec<u8>, usize, usize)>,
}

/// hyper answers a request it cannot parse itself (400 bad request line or header, 414 URI
/// too long, 431 headers too large) with an empty body, and has no hook to change that. Its
/// answer is a bare head (no body, no `content-length` but 0) written on its own; every
/// response of ours has a JSON body. So such a head is recognised here, on its way out, and
/// replaced by the same status with a JSON body like every other error (issue #21, item 8).
fn json_for_hyper_error(head: &[u8]) -> Option<Vec<u8>> {
    const ERRORS: [(&[u8], &str); 3] = [
        (
            b"HTTP/1.1 400 Bad Request\r\n",
            "malformed request: the request line or a header could not be parsed",
        ),
        (b"HTTP/1.1 414 URI Too Long\r\n", "request URI too long"),
        (
            b"HTTP/1.1 431 Request Header Fields Too Large\r\n",
            "request headers too large (too many or too long)",
        ),
    ];
    if head.len() > 1024 || !head.ends_with(b"\r\n\r\n") {
        return None;
    }
    let (status, message) = ERRORS.iter().find(|(s, _)| head.starts_with(s))?;
    let text = String::from_utf8_lossy(head).to_ascii_lowercase();
    let empty = match text.find("content-length:") {
        Some(i) => text[i + 15..].trim_start().starts_with("0\r\n"),
        None => !text.contains("transfer-encoding"),
    };
    if !empty {
        return None;
    }
    let body = serde_json::json!({ "error": message }).to_string();
    let mut out = status.to_vec();
    out.extend_from_slice(
        format!(
            "content-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
            body.len()
        )
        .as_bytes(),
    );
    Some(out)
}

impl CappedStream {
    /// Writes the pending rewrite; `Ready(Ok(n))` with the length hyper asked for once done.
    fn poll_rewrite(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<usize>> {
        loop {
            let Some((bytes, done, asked)) = self.rewrite.as_mut() else {
                return Poll::Ready(Ok(0));
            };
            if *done >= bytes.len() {
                let asked = *asked;
                self.rewrite = None;
                return Poll::Ready(Ok(asked));
            }
            match Pin::new(&mut self.stream).poll_write(cx, &bytes[*done..]) {
                Poll::Ready(Ok(0)) => return Poll::Ready(Err(io::ErrorKind::WriteZero.into())),
                Poll::Ready(Ok(n)) => *done += n,
                other => return other,
            }
        }
    }
}

impl CappedStream {
    /// Its entry in the registry (for the serving task and its requests).
    pub fn conn(&self) -> &Arc<ConnInfo> {
        &self.conn
    }
}

impl Drop for CappedStream {
    fn drop(&mut self) {
        self.open.fetch_sub(1, Ordering::Relaxed);
    }
}

impl axum::serve::Listener for CappedListener {
    type Io = CappedStream;
    type Addr = std::net::SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            // A free slot goes to the waiting room first.
            if !self.waiting.is_empty() {
                if let Ok(slot) = self.slots.clone().try_acquire_owned() {
                    if let Some(w) = self.next_waiting() {
                        if let Some(io) = self.open_with(w.stream, w.addr, slot) {
                            return (io, w.addr);
                        }
                    }
                    continue;
                }
            }
            let slots = self.slots.clone();
            let someone_waits = !self.waiting.is_empty();
            let room = self.room();
            let woke = tokio::select! {
                r = self.inner.accept(), if room => Woke::Accepted(r),
                Ok(slot) = slots.acquire_owned(), if someone_waits => Woke::Slot(slot),
                // While every slot is busy, idle connections are closed as they qualify.
                _ = tokio::time::sleep(MAKE_ROOM_EVERY), if someone_waits => Woke::Tick,
            };
            match woke {
                Woke::Accepted(Ok((stream, addr))) => {
                    if self.waiting.is_empty() {
                        if let Ok(slot) = self.slots.clone().try_acquire_owned() {
                            if let Some(io) = self.open_with(stream, addr, slot) {
                                return (io, addr);
                            }
                            continue;
                        }
                        self.registry.make_room();
                    }
                    self.waiting.push_back(Waiting {
                        stream,
                        addr,
                        since: std::time::Instant::now(),
                    });
                }
                // Out of file descriptors and the like: wait a little instead of spinning.
                Woke::Accepted(Err(e)) => {
                    tracing::debug!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                Woke::Slot(slot) => {
                    if let Some(w) = self.next_waiting() {
                        if let Some(io) = self.open_with(w.stream, w.addr, slot) {
                            return (io, w.addr);
                        }
                    }
                }
                Woke::Tick => self.registry.make_room(),
            }
        }
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        self.inner.local_addr()
    }
}

impl AsyncRead for CappedStream {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_read(cx, buf)
    }
}

impl AsyncWrite for CappedStream {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        if this.rewrite.is_none() {
            if let Some(json) = json_for_hyper_error(buf) {
                this.rewrite = Some((json, 0, buf.len()));
            }
        }
        if this.rewrite.is_some() {
            return this.poll_rewrite(cx);
        }
        Pin::new(&mut this.stream).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        let first = bufs.iter().find(|b| !b.is_empty());
        let only = bufs.iter().filter(|b| !b.is_empty()).count() == 1;
        if this.rewrite.is_none() && only {
            if let Some(json) = first.and_then(|b| json_for_hyper_error(b)) {
                this.rewrite = Some((json, 0, first.map_or(0, |b| b.len())));
            }
        }
        if this.rewrite.is_some() {
            return this.poll_rewrite(cx);
        }
        Pin::new(&mut this.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

#[cfg(test)]
mod tests {
    use super::json_for_hyper_error;

    #[test]
    fn only_hypers_bare_error_heads_are_rewritten() {
        let bare =
            b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\ndate: x\r\n\r\n";
        let out = String::from_utf8(json_for_hyper_error(bare).unwrap()).unwrap();
        assert!(out.starts_with("HTTP/1.1 431 "), "{out}");
        let body = out.split_once("\r\n\r\n").unwrap().1;
        let j: serde_json::Value = serde_json::from_str(body).unwrap();
        assert!(j["error"].as_str().unwrap().contains("headers"));
        assert!(out.contains(&format!("content-length: {}\r\n", body.len())));
        assert!(json_for_hyper_error(b"HTTP/1.1 400 Bad Request\r\ndate: x\r\n\r\n").is_some());
        // Ours (a JSON body) and other statuses pass untouched.
        let ours = b"HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\ncontent-length: 20\r\n\r\n";
        assert!(json_for_hyper_error(ours).is_none());
        assert!(json_for_hyper_error(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n").is_none());
        assert!(
            json_for_hyper_error(b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n").is_none()
        );
    }
}
