//! systemd's notify protocol (`sd_notify`): datagrams such as `READY=1` or `WATCHDOG=1` sent
//! to the socket named by `NOTIFY_SOCKET` (a path, or `@name` for the abstract namespace).
//! Written here in a few lines instead of a dependency; without `NOTIFY_SOCKET` nothing is
//! sent.

use std::io;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

/// A connection to the service manager's notify socket.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    addr: std::os::unix::net::SocketAddr,
}

impl Notifier {
    /// The notifier of `NOTIFY_SOCKET`, if set and usable.
    pub fn from_env() -> Option<Self> {
        let path = std::env::var("NOTIFY_SOCKET").ok()?;
        match Self::new(&path) {
            Ok(n) => Some(n),
            Err(e) => {
                tracing::warn!(socket = %path, error = %e, "NOTIFY_SOCKET is not usable");
                None
            }
        }
    }

    /// A notifier for `path` (`@name` = abstract namespace).
    pub fn new(path: &str) -> io::Result<Self> {
        let addr = match path.strip_prefix('@') {
            Some(name) => {
                use std::os::linux::net::SocketAddrExt;
                std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?
            }
            None => std::os::unix::net::SocketAddr::from_pathname(path)?,
        };
        Ok(Self {
            socket: UnixDatagram::unbound()?,
            addr,
        })
    }

    /// Sends one message (newline-separated assignments).
    pub fn send(&self, msg: &str) -> io::Result<()> {
        self.socket
            .send_to_addr(msg.as_bytes(), &self.addr)
            .map(|_| ())
    }

    fn send_logged(&self, msg: &str) {
        if let Err(e) = self.send(msg) {
            tracing::warn!(error = %e, message = %msg.replace('\n', " "), "sd_notify failed");
        }
    }

    /// `READY=1` with a status line.
    pub fn ready(&self, status: &str) {
        self.send_logged(&format!("READY=1\nSTATUS={status}"));
    }

    /// `WATCHDOG=1`.
    pub fn watchdog(&self) {
        self.send_logged("WATCHDOG=1");
    }

    /// `STATUS=...` (shown by `systemctl status`).
    pub fn status(&self, status: &str) {
        self.send_logged(&format!("STATUS={status}"));
    }

    /// `STOPPING=1`.
    pub fn stopping(&self) {
        self.send_logged("STOPPING=1");
    }
}

/// The watchdog period systemd asks for (`WATCHDOG_USEC`, for this process if
/// `WATCHDOG_PID` is set), if any.
pub fn watchdog_from_env() -> Option<Duration> {
    if let Ok(pid) = std::env::var("WATCHDOG_PID") {
        if pid.trim().parse::<u32>().ok()? != std::process::id() {
            return None;
        }
    }
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.trim().parse().ok()?;
    (usec > 0).then(|| Duration::from_micros(usec))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_reach_a_bound_socket() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let server = UnixDatagram::bind(&path).unwrap();
        let n = Notifier::new(path.to_str().unwrap()).unwrap();
        n.ready("source up");
        n.watchdog();
        let mut buf = [0u8; 256];
        let k = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"READY=1\nSTATUS=source up");
        let k = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"WATCHDOG=1");
    }

    #[test]
    fn abstract_names_work() {
        let name = format!("dispwatch-test-{}", std::process::id());
        use std::os::linux::net::SocketAddrExt;
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let server = UnixDatagram::bind_addr(&addr).unwrap();
        Notifier::new(&format!("@{name}")).unwrap().stopping();
        let mut buf = [0u8; 64];
        let k = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"STOPPING=1");
    }
}
