//! The script ports (30002 secondary, 30003 real-time): a client sends URScript text; the
//! controller compiles and runs it. The simulated cell stores the program and marks it
//! running; when it is pih's servo program ([`ur::ServoProgram::parse`]: the text
//! [`ur::Registers::script`] makes) the simulator emulates it on its register table.

use std::io::Read;
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use super::{CellStatus, PortError};
use ur::ServoProgram;

/// Longest program accepted (a real controller's limit is of this order).
const MAX_PROGRAM_BYTES: usize = 1 << 20;

/// A script-port server on a background thread.
#[derive(Debug)]
pub struct ScriptServer {
    addr: SocketAddr,
}

impl ScriptServer {
    /// Listens on `addr`; every program received is stored in `status` and started.
    pub fn bind(addr: &str, status: CellStatus) -> Result<Self, PortError> {
        let addr =
            super::spawn_server(addr, "script-port", move |stream| receive(stream, &status))?;
        Ok(Self { addr })
    }

    /// The address clients connect to.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }
}

/// Reads one program: the text up to the `end` that closes its top-level `def`, or up to
/// the client closing the connection.
fn receive(mut stream: TcpStream, status: &CellStatus) {
    let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
    let mut text = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match stream.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => {
                text.extend_from_slice(&buf[..n]);
                if text.len() > MAX_PROGRAM_BYTES || program_complete(&text) {
                    break;
                }
            }
        }
    }
    let program = String::from_utf8_lossy(&text).into_owned();
    if program.trim().is_empty() || text.len() > MAX_PROGRAM_BYTES {
        return;
    }
    if let Ok(mut s) = status.lock() {
        // pih's servo program runs until it exits or is stopped. Any other program (pih sends
        // only a `stopl` on the real-time port) is run as far as the simulator can: the arm
        // holds and the program ends at once.
        s.servo = ServoProgram::parse(&program);
        s.program = Some(program);
        s.program_running =
            s.servo.is_some() && s.mode == super::RobotMode::Running && !s.protective_stop;
        s.program_stopped_by = None;
    }
}

/// Whether `text` holds a whole `def ... end` program (its top-level `end` reached).
fn program_complete(text: &[u8]) -> bool {
    let text = String::from_utf8_lossy(text);
    let mut depth = 0i32;
    let mut seen_def = false;
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        let first = line.split_whitespace().next().unwrap_or("");
        match first {
            "def" | "thread" => {
                depth += 1;
                seen_def = true;
            }
            "while" | "if" | "for" => depth += 1,
            "end" => {
                depth -= 1;
                if seen_def && depth == 0 {
                    return true;
                }
            }
            _ => {}
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::CellState;
    use std::sync::{Arc, Mutex};
    use ur::{Registers, upload_script};

    #[test]
    fn the_servo_program_is_whole_and_balanced() {
        let script = Registers::default().script(9);
        assert!(program_complete(script.as_bytes()));
        assert!(!program_complete(
            b"def f():\n  while True:\n    sync()\n  end\n"
        ));
        assert!(script.contains("rtde_set_watchdog"));
    }

    #[test]
    fn an_uploaded_program_is_stored_and_started() {
        let status = Arc::new(Mutex::new(CellState::default()));
        let server =
            ScriptServer::bind("127.0.0.1:0", status.clone()).unwrap_or_else(|e| panic!("{e}"));
        let script = Registers::default().script(9);
        upload_script(
            &server.local_addr().to_string(),
            &script,
            Duration::from_secs(2),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        for _ in 0..200 {
            if status.lock().map(|s| s.program_running).unwrap_or(false) {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let s = status.lock().unwrap_or_else(|e| panic!("{e}"));
        assert!(s.program_running);
        assert_eq!(s.program.as_deref().map(str::trim), Some(script.trim()));
        let servo = s.servo.as_ref().expect("read as pih's servo program");
        assert_eq!((servo.registers.offset(), servo.session), (24, 9));
    }
}
