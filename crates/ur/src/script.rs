//! The script ports (30002 secondary, 30003 real-time): a client sends URScript text; the
//! controller compiles and runs it.

use std::io::Write;
use std::net::TcpStream;
use std::time::Duration;

use crate::PortError;

/// Sends `program` to a script port (`addr`, e.g. `ROBOT:30002`).
pub fn upload_script(addr: &str, program: &str, timeout: Duration) -> Result<(), PortError> {
    let io = |what, source| PortError::Io {
        what,
        addr: addr.to_owned(),
        source,
    };
    let mut stream = TcpStream::connect(addr).map_err(|e| io("cannot connect to", e))?;
    stream
        .set_write_timeout(Some(timeout))
        .map_err(|e| io("cannot configure", e))?;
    stream
        .write_all(program.as_bytes())
        .and_then(|()| stream.write_all(b"\n"))
        .and_then(|()| stream.flush())
        .map_err(|e| io("cannot send the program to", e))
}
