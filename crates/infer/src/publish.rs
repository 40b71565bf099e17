//! The estimate stream a controller subscribes to: newline-delimited JSON over TCP, one
//! object per frame (the same line `infer` prints on stdout).
//!
//! Any number of subscribers may connect at any time; each receives the lines published
//! after it connected. A subscriber that stops reading is dropped once its socket buffer
//! is full (publishing never blocks the estimator for long), as is one that disconnects.

use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Errors of the publisher.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PublishError {
    /// The listening socket could not be opened.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: String,
        /// The OS error.
        source: std::io::Error,
    },
}

/// A TCP server that broadcasts lines to its subscribers.
#[derive(Debug)]
pub struct Publisher {
    addr: SocketAddr,
    subscribers: Arc<Mutex<Vec<TcpStream>>>,
}

/// How long a write to one subscriber may block before it is dropped.
const WRITE_TIMEOUT: Duration = Duration::from_millis(20);

impl Publisher {
    /// Listens on `addr` (e.g. `127.0.0.1:7878`; port 0 picks a free one) and accepts
    /// subscribers on a background thread.
    pub fn bind(addr: &str) -> Result<Self, PublishError> {
        let bind_err = |source| PublishError::Bind {
            addr: addr.to_owned(),
            source,
        };
        let listener = TcpListener::bind(addr).map_err(bind_err)?;
        let local = listener.local_addr().map_err(bind_err)?;
        let subscribers = Arc::new(Mutex::new(Vec::new()));
        let accepted = Arc::clone(&subscribers);
        std::thread::Builder::new()
            .name("infer-publish".into())
            .spawn(move || {
                for stream in listener.incoming().flatten() {
                    let _ = stream.set_nodelay(true);
                    let _ = stream.set_write_timeout(Some(WRITE_TIMEOUT));
                    if let Ok(mut list) = accepted.lock() {
                        list.push(stream);
                    }
                }
            })
            .map_err(bind_err)?;
        Ok(Self {
            addr: local,
            subscribers,
        })
    }

    /// The address subscribers connect to.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Number of connected subscribers.
    pub fn subscribers(&self) -> usize {
        self.subscribers.lock().map(|l| l.len()).unwrap_or(0)
    }

    /// Sends `line` (a newline is appended) to every subscriber, dropping those that fail.
    pub fn publish(&self, line: &str) {
        let Ok(mut list) = self.subscribers.lock() else {
            return;
        };
        let mut bytes = Vec::with_capacity(line.len() + 1);
        bytes.extend_from_slice(line.as_bytes());
        bytes.push(b'\n');
        list.retain_mut(|s| s.write_all(&bytes).is_ok());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader};

    /// A publisher with one connected subscriber (the accept thread has taken it).
    fn connected() -> (Publisher, TcpStream) {
        let publisher = Publisher::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
        let client = TcpStream::connect(publisher.local_addr()).unwrap_or_else(|e| panic!("{e}"));
        for _ in 0..200 {
            if publisher.subscribers() == 1 {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(publisher.subscribers(), 1);
        (publisher, client)
    }

    #[test]
    fn subscribers_receive_lines_published_after_they_connect() {
        let (publisher, client) = connected();
        publisher.publish(r#"{"frame":0}"#);
        publisher.publish(r#"{"frame":1}"#);
        let mut lines = BufReader::new(client).lines();
        let first = lines.next().and_then(Result::ok);
        let second = lines.next().and_then(Result::ok);
        assert_eq!(first.as_deref(), Some(r#"{"frame":0}"#));
        assert_eq!(second.as_deref(), Some(r#"{"frame":1}"#));
    }

    #[test]
    fn a_disconnected_subscriber_is_dropped() {
        let (publisher, client) = connected();
        drop(client);
        // The first write after a close may still succeed (the peer's RST comes back later).
        for _ in 0..50 {
            publisher.publish("x");
            if publisher.subscribers() == 0 {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(publisher.subscribers(), 0);
    }
}
