//! The dashboard client (port 29999): one command a line, one answer a line.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::Duration;

use crate::PortError;

/// The first line a UR dashboard server sends on connection.
pub const GREETING: &str = "Connected: Universal Robots Dashboard Server";

/// A dashboard client: sends a command, returns the answer line.
#[derive(Debug)]
pub struct DashboardClient {
    addr: String,
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

impl DashboardClient {
    /// Connects and checks the greeting.
    pub fn connect(addr: &str, timeout: Duration) -> Result<Self, PortError> {
        let io = |what, source| PortError::Io {
            what,
            addr: addr.to_owned(),
            source,
        };
        let stream = TcpStream::connect(addr).map_err(|e| io("cannot connect to", e))?;
        stream
            .set_read_timeout(Some(timeout))
            .map_err(|e| io("cannot configure", e))?;
        let writer = stream.try_clone().map_err(|e| io("cannot configure", e))?;
        let mut client = Self {
            addr: addr.to_owned(),
            reader: BufReader::new(stream),
            writer,
        };
        let greeting = client.read_line()?;
        if !greeting.starts_with(GREETING) {
            return Err(PortError::Protocol {
                addr: addr.to_owned(),
                request: "(connect)".into(),
                answer: greeting,
            });
        }
        Ok(client)
    }

    fn read_line(&mut self) -> Result<String, PortError> {
        let mut line = String::new();
        let n = self
            .reader
            .read_line(&mut line)
            .map_err(|e| PortError::Io {
                what: "cannot read from",
                addr: self.addr.clone(),
                source: e,
            })?;
        if n == 0 {
            return Err(PortError::Io {
                what: "connection closed by",
                addr: self.addr.clone(),
                source: std::io::Error::from(std::io::ErrorKind::UnexpectedEof),
            });
        }
        Ok(line.trim_end().to_owned())
    }

    /// Sends `command` and returns the answer.
    pub fn command(&mut self, command: &str) -> Result<String, PortError> {
        writeln!(self.writer, "{command}").map_err(|e| PortError::Io {
            what: "cannot write to",
            addr: self.addr.clone(),
            source: e,
        })?;
        self.read_line()
    }
}
