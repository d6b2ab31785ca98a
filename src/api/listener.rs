//! A TCP listener that keeps at most N connections open: `accept` waits for a free slot, and
//! the slot is freed when the connection's stream is dropped. Each connection's kernel send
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

/// See the module doc.
pub struct CappedListener {
    inner: TcpListener,
    slots: Arc<Semaphore>,
    open: Arc<AtomicU64>,
    send_buffer_bytes: Option<u32>,
}

impl CappedListener {
    /// `open` counts the connections currently open (for metrics).
    pub fn new(inner: TcpListener, max_connections: usize, open: Arc<AtomicU64>) -> Self {
        Self {
            inner,
            slots: Arc::new(Semaphore::new(max_connections.max(1))),
            open,
            send_buffer_bytes: None,
        }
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
            // The semaphore is never closed, so acquiring only waits.
            let Ok(slot) = self.slots.clone().acquire_owned().await else {
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            };
            match self.inner.accept().await {
                Ok((stream, addr)) => {
                    let _ = stream.set_nodelay(true);
                    if let Some(b) = self.send_buffer_bytes {
                        if let Err(e) = cap_send_buffer(&stream, b) {
                            tracing::debug!(error = %e, "cannot cap the send buffer");
                        }
                    }
                    self.open.fetch_add(1, Ordering::Relaxed);
                    let io = CappedStream {
                        stream,
                        _slot: slot,
                        open: self.open.clone(),
                    };
                    return (io, addr);
                }
                // Out of file descriptors and the like: wait a little instead of spinning.
                Err(e) => {
                    tracing::debug!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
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
        Pin::new(&mut self.get_mut().stream).poll_write(cx, buf)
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
        Pin::new(&mut self.get_mut().stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}
