//! The Robotiq 2F-85 through its URCap's socket (port 63352): ASCII lines `SET <VAR> <n> …`
//! answered `ack`, and `GET <VAR>` answered `<VAR> <n>`, for ACT (activate), GTO (go to),
//! POS (0 open … 255 closed), SPE and FOR (0–255). The policy's `gripper ∈ [0, 1]` maps to POS.
//! `GripperEmulator` serves the same protocol with a finger position that ramps toward the
//! request, for tests and the emulated robot.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::error::{Error, Result};

pub const PORT: u16 = 63352;
const VARS: [&str; 8] = ["ACT", "GTO", "POS", "SPE", "FOR", "STA", "PRE", "OBJ"];

/// The policy's command (0 open, 1 closed) as a 2F-85 position request.
pub fn position_request(g: f64) -> u8 {
    (g.clamp(0.0, 1.0) * 255.0).round() as u8
}

pub struct GripperClient {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

impl GripperClient {
    pub fn connect(addr: &str, timeout: Duration) -> Result<Self> {
        let a = addr.to_socket_addrs().map_err(|e| Error::Runtime(format!("gripper {addr}: {e}")))?.next().ok_or_else(|| Error::Runtime(format!("gripper {addr}: no address")))?;
        let s = TcpStream::connect_timeout(&a, timeout).map_err(|e| Error::Runtime(format!("gripper {addr}: {e}")))?;
        s.set_read_timeout(Some(timeout)).map_err(|e| Error::Runtime(e.to_string()))?;
        let writer = s.try_clone().map_err(|e| Error::Runtime(e.to_string()))?;
        Ok(GripperClient { reader: BufReader::new(s), writer })
    }

    fn line(&mut self, cmd: &str) -> Result<String> {
        self.writer.write_all(format!("{cmd}\n").as_bytes()).map_err(|e| Error::Runtime(format!("gripper: {cmd}: {e}")))?;
        let mut l = String::new();
        self.reader.read_line(&mut l).map_err(|e| Error::Runtime(format!("gripper: {cmd}: {e}")))?;
        if l.is_empty() {
            return Err(Error::Runtime(format!("gripper: {cmd}: the socket closed")));
        }
        Ok(l.trim().to_string())
    }

    fn set(&mut self, pairs: &[(&str, u8)]) -> Result<()> {
        let cmd = format!("SET {}", pairs.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(" "));
        match self.line(&cmd)?.as_str() {
            "ack" => Ok(()),
            other => Err(Error::Runtime(format!("gripper: {cmd}: answered '{other}'"))),
        }
    }

    pub fn get(&mut self, var: &str) -> Result<u8> {
        let a = self.line(&format!("GET {var}"))?;
        a.strip_prefix(var).and_then(|r| r.trim().parse().ok()).ok_or_else(|| Error::Runtime(format!("gripper: GET {var}: answered '{a}'")))
    }

    /// Activates the gripper with full speed and the given force (0–255).
    pub fn activate(&mut self, force: u8) -> Result<()> {
        self.set(&[("ACT", 1)])?;
        self.set(&[("SPE", 255), ("FOR", force), ("GTO", 1)])
    }

    /// Sends the policy's command.
    pub fn command(&mut self, g: f64) -> Result<()> {
        self.set(&[("POS", position_request(g))])
    }

    /// The finger position as a closure in [0, 1].
    pub fn closure(&mut self) -> Result<f64> {
        Ok(self.get("POS")? as f64 / 255.0)
    }
}

#[derive(Debug, Default)]
struct Regs {
    vals: [u8; 8],
    pos: f64,
    t: Option<Instant>,
    /// The fingers are a simulation's, which sets the position (`set_position`).
    external: bool,
}

impl Regs {
    /// The fingers ramp toward PRE at up to 255 counts per 0.6 s at full speed, once activated
    /// and told to go.
    fn advance(&mut self) {
        let now = Instant::now();
        let dt = self.t.map_or(0.0, |t| now.duration_since(t).as_secs_f64());
        self.t = Some(now);
        if self.vals[0] == 1 && self.vals[1] == 1 && !self.external {
            let target = self.vals[6] as f64;
            let rate = 425.0 * (0.2 + 0.8 * self.vals[3] as f64 / 255.0);
            let step = (target - self.pos).clamp(-rate * dt, rate * dt);
            self.pos += step;
        }
        self.vals[2] = self.pos.round() as u8;
        self.vals[5] = if self.vals[0] == 1 { 3 } else { 0 };
    }
}

pub struct GripperEmulator {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    regs: Arc<Mutex<Regs>>,
}

impl GripperEmulator {
    pub fn start(bind: &str) -> Result<Self> {
        let l = TcpListener::bind(bind).map_err(|e| Error::Runtime(format!("gripper emulator: cannot listen on {bind}: {e}")))?;
        let addr = l.local_addr().map_err(|e| Error::Runtime(e.to_string()))?;
        l.set_nonblocking(true).map_err(|e| Error::Runtime(e.to_string()))?;
        let stop = Arc::new(AtomicBool::new(false));
        let regs = Arc::new(Mutex::new(Regs::default()));
        let (st, rg) = (stop.clone(), regs.clone());
        std::thread::spawn(move || {
            while !st.load(Ordering::Relaxed) {
                match l.accept() {
                    Ok((s, _)) => {
                        let rg = rg.clone();
                        std::thread::spawn(move || serve(s, &rg));
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        });
        Ok(GripperEmulator { addr, stop, regs })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The last position request (PRE, 0–255).
    pub fn request(&self) -> u8 {
        self.regs.lock().unwrap_or_else(|p| p.into_inner()).vals[6]
    }

    /// From now on the finger position is what the caller measures (a simulated gripper).
    pub fn set_position(&self, pos: u8) {
        let mut r = self.regs.lock().unwrap_or_else(|p| p.into_inner());
        r.external = true;
        r.pos = pos as f64;
        r.vals[2] = pos;
    }

    /// The current finger position (0–255).
    pub fn position(&self) -> u8 {
        let mut r = self.regs.lock().unwrap_or_else(|p| p.into_inner());
        r.advance();
        r.vals[2]
    }
}

impl Drop for GripperEmulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Answers one client's lines; anything malformed gets `?` and the session goes on, as the
/// URCap does.
fn serve(s: TcpStream, regs: &Mutex<Regs>) {
    let Ok(mut w) = s.try_clone() else { return };
    for line in BufReader::new(s).lines() {
        let Ok(line) = line else { return };
        let words: Vec<&str> = line.split_whitespace().collect();
        let mut r = regs.lock().unwrap_or_else(|p| p.into_inner());
        r.advance();
        let answer = match words.as_slice() {
            ["GET", var] => VARS.iter().position(|v| v == var).map(|i| format!("{var} {}", r.vals[i])),
            ["SET", rest @ ..] if !rest.is_empty() && rest.len() % 2 == 0 => {
                let parsed: Option<Vec<(usize, u8)>> = rest.chunks(2).map(|kv| Some((VARS.iter().position(|v| *v == kv[0])?, kv[1].parse::<u8>().ok()?))).collect();
                parsed.map(|kvs| {
                    for (i, v) in kvs {
                        // A position request sets PRE (the echo); the fingers move toward it.
                        if i == 2 { r.vals[6] = v } else { r.vals[i] = v }
                    }
                    "ack".to_string()
                })
            }
            _ => None,
        };
        drop(r);
        if w.write_all(format!("{}\n", answer.unwrap_or_else(|| "?".into())).as_bytes()).is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_policy_command_drives_the_fingers_over_the_socket() {
        assert_eq!((position_request(0.0), position_request(0.5), position_request(1.0), position_request(7.0)), (0, 128, 255, 255));
        let emu = GripperEmulator::start("127.0.0.1:0").unwrap();
        let mut g = GripperClient::connect(&emu.addr().to_string(), Duration::from_secs(1)).unwrap();
        // Not activated: a command does not move the fingers.
        g.command(1.0).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(g.get("POS").unwrap(), 0);
        g.activate(100).unwrap();
        assert_eq!(g.get("FOR").unwrap(), 100);
        assert_eq!(g.get("STA").unwrap(), 3);
        g.command(1.0).unwrap();
        std::thread::sleep(Duration::from_millis(900));
        assert!((g.closure().unwrap() - 1.0).abs() < 1e-9);
        g.command(0.5).unwrap();
        std::thread::sleep(Duration::from_millis(600));
        assert_eq!(g.get("POS").unwrap(), 128);
        assert_eq!(emu.position(), 128);
        // Garbage gets '?', and the session goes on.
        assert!(g.get("XYZ").is_err());
        assert!(g.set(&[("POS", 1)]).is_ok());
    }
}
