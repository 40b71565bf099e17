//! Errors of the line and script ports.

/// A dashboard or script-port connection failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PortError {
    /// A socket could not be opened, read or written.
    #[error("{what} {addr}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The peer or local address.
        addr: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The peer answered something unexpected.
    #[error("{addr}: unexpected answer {answer:?} to {request:?}")]
    Protocol {
        /// The peer.
        addr: String,
        /// What was sent.
        request: String,
        /// What came back.
        answer: String,
    },
}
