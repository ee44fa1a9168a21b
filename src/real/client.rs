//! The RTDE client: negotiates protocol version 2, sets up output and input recipes, and once
//! started, receives data packages on its own thread, keeping the latest sample (and a
//! count) for the control loop; input packages are written from the caller's thread.

use std::io::{ErrorKind, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::real::rtde::{self, Decoder, Kind, Package, Recipe, Value, parse_types};

fn net(what: &str) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::Runtime(format!("rtde: {what}: {e}"))
}

pub struct Client {
    sock: TcpStream,
    dec: Decoder,
    timeout: Duration,
    /// Text messages the controller sent while we waited for answers.
    pub messages: Vec<String>,
}

/// One received data package.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub values: Vec<Value>,
    /// Packages received so far, this one included.
    pub count: u64,
    pub received: Instant,
}

impl Client {
    pub fn connect(addr: &str, timeout: Duration) -> Result<Client> {
        let a = addr.to_socket_addrs().map_err(net(addr))?.next().ok_or_else(|| Error::Runtime(format!("rtde: {addr}: no address")))?;
        let sock = TcpStream::connect_timeout(&a, timeout).map_err(net(addr))?;
        sock.set_nodelay(true).map_err(net(addr))?;
        sock.set_read_timeout(Some(timeout)).map_err(net(addr))?;
        Ok(Client { sock, dec: Decoder::default(), timeout, messages: Vec::new() })
    }

    fn send(&mut self, p: Package) -> Result<()> {
        self.sock.write_all(&p.encode()).map_err(net("send"))
    }

    /// Waits for the answer of `kind`, keeping text messages on the way.
    fn answer(&mut self, kind: Kind) -> Result<Vec<u8>> {
        let deadline = Instant::now() + self.timeout;
        let mut buf = [0u8; 4096];
        loop {
            while let Some(p) = self.dec.next().map_err(|e| Error::Runtime(format!("rtde: {e}")))? {
                if p.kind == kind {
                    return Ok(p.payload);
                }
                if p.kind == Kind::TextMessage {
                    self.messages.push(String::from_utf8_lossy(&p.payload).into_owned());
                }
            }
            if Instant::now() > deadline {
                return Err(Error::Runtime(format!("rtde: no answer to {:?} within {:?}", kind, self.timeout)));
            }
            match self.sock.read(&mut buf) {
                Ok(0) => return Err(Error::Runtime("rtde: the controller closed the connection".into())),
                Ok(n) => self.dec.feed(&buf[..n]),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) => return Err(net("receive")(e)),
            }
        }
    }

    pub fn negotiate(&mut self) -> Result<()> {
        self.send(Package::new(Kind::RequestProtocolVersion, rtde::PROTOCOL_VERSION.to_be_bytes().to_vec()))?;
        match self.answer(Kind::RequestProtocolVersion)?.first() {
            Some(1) => Ok(()),
            _ => Err(Error::Runtime(format!("rtde: the controller refused protocol version {}", rtde::PROTOCOL_VERSION))),
        }
    }

    /// (major, minor, bugfix, build).
    pub fn controller_version(&mut self) -> Result<[u32; 4]> {
        self.send(Package::new(Kind::GetUrcontrolVersion, Vec::new()))?;
        let p = self.answer(Kind::GetUrcontrolVersion)?;
        if p.len() < 16 {
            return Err(Error::Runtime(format!("rtde: controller version answer has {} bytes, expected 16", p.len())));
        }
        Ok(std::array::from_fn(|i| u32::from_be_bytes(rtde::be_bytes(&p[4 * i..]))))
    }

    fn recipe(&mut self, kind: Kind, payload: Vec<u8>, names: &[&str]) -> Result<Recipe> {
        self.send(Package::new(kind, payload))?;
        let p = self.answer(kind)?;
        let (&id, types) = p.split_first().ok_or_else(|| Error::Runtime("rtde: empty recipe answer".into()))?;
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let types = parse_types(&names, &String::from_utf8_lossy(types)).map_err(|e| Error::Runtime(format!("rtde: {e}")))?;
        if id == 0 {
            return Err(Error::Runtime(format!("rtde: the controller refused the recipe {names:?}")));
        }
        Ok(Recipe { id, names, types })
    }

    pub fn setup_outputs(&mut self, names: &[&str], hz: f64) -> Result<Recipe> {
        let mut pl = hz.to_be_bytes().to_vec();
        pl.extend(names.join(",").as_bytes());
        self.recipe(Kind::SetupOutputs, pl, names)
    }

    pub fn setup_inputs(&mut self, names: &[&str]) -> Result<Recipe> {
        self.recipe(Kind::SetupInputs, names.join(",").into_bytes(), names)
    }

    /// Starts the stream of `outputs`; from here on a receiver thread owns the reading side.
    pub fn start(mut self, outputs: Recipe) -> Result<Streaming> {
        self.send(Package::new(Kind::Start, Vec::new()))?;
        if self.answer(Kind::Start)?.first() != Some(&1) {
            return Err(Error::Runtime("rtde: the controller refused to start".into()));
        }
        let latest = Arc::new(Mutex::new(None::<Sample>));
        let failed = Arc::new(Mutex::new(None::<String>));
        let stop = Arc::new(AtomicBool::new(false));
        let count = Arc::new(AtomicU64::new(0));
        let writer = self.sock.try_clone().map_err(net("clone"))?;
        self.sock.set_read_timeout(Some(Duration::from_millis(20))).map_err(net("timeout"))?;
        let (l, f, s, c) = (latest.clone(), failed.clone(), stop.clone(), count.clone());
        let mut sock = self.sock;
        let mut dec = self.dec;
        let thread = std::thread::spawn(move || {
            let mut buf = [0u8; 8192];
            let fail = |m: String| *f.lock().unwrap_or_else(|p| p.into_inner()) = Some(m);
            while !s.load(Ordering::Relaxed) {
                match sock.read(&mut buf) {
                    Ok(0) => return fail("the controller closed the connection".into()),
                    Ok(n) => dec.feed(&buf[..n]),
                    Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => continue,
                    Err(e) => return fail(e.to_string()),
                }
                loop {
                    match dec.next() {
                        Ok(Some(p)) if p.kind == Kind::DataPackage => match outputs.decode(&p.payload) {
                            Ok(values) => {
                                let n = c.fetch_add(1, Ordering::Relaxed) + 1;
                                *l.lock().unwrap_or_else(|p| p.into_inner()) = Some(Sample { values, count: n, received: Instant::now() });
                            }
                            Err(e) => return fail(e.to_string()),
                        },
                        Ok(Some(_)) => {}
                        Ok(None) => break,
                        Err(e) => return fail(e.to_string()),
                    }
                }
            }
        });
        Ok(Streaming { writer: Mutex::new(writer), latest, failed, stop, count, thread: Some(thread) })
    }
}

pub struct Streaming {
    writer: Mutex<TcpStream>,
    latest: Arc<Mutex<Option<Sample>>>,
    failed: Arc<Mutex<Option<String>>>,
    stop: Arc<AtomicBool>,
    count: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl Streaming {
    /// The newest sample, or the reason the stream died.
    pub fn latest(&self) -> Result<Option<Sample>> {
        if let Some(e) = self.failed.lock().unwrap_or_else(|p| p.into_inner()).clone() {
            return Err(Error::Runtime(format!("rtde: stream lost: {e}")));
        }
        Ok(self.latest.lock().unwrap_or_else(|p| p.into_inner()).clone())
    }

    pub fn received(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    pub fn send_inputs(&self, recipe: &Recipe, values: &[Value]) -> Result<()> {
        let p = recipe.encode(values).map_err(|e| Error::Runtime(format!("rtde: {e}")))?;
        self.writer.lock().unwrap_or_else(|p| p.into_inner()).write_all(&p.encode()).map_err(net("send inputs"))
    }
}

impl Drop for Streaming {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.writer.lock().map(|w| w.shutdown(std::net::Shutdown::Both));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
