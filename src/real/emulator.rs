//! A stand-in controller that speaks RTDE on a TCP port: protocol negotiation, the controller
//! version, output and input recipes, start/pause, data packages streamed at the requested
//! frequency on each client's own thread, and input packages written into its registers.
//! Values come from an `ControllerState` that the caller (or a simulator thread) updates;
//! variables it does not simulate are well-typed zeros. A client that sends garbage is
//! dropped with the error logged; the others keep being served.

use std::collections::HashMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::real::rtde::{Decoder, Kind, Package, PROTOCOL_VERSION, Recipe, Value, VarType};
use crate::real::vars;

/// What a controller reports over RTDE (the emulator serves it; `Ur3eEnv` reads it back).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerState {
    pub q: [f64; 6],
    pub qd: [f64; 6],
    pub target_q: [f64; 6],
    /// Pose as (x, y, z, rx, ry, rz), axis-angle, as RTDE reports it.
    pub tcp: [f64; 6],
    pub tcp_speed: [f64; 6],
    /// 7 = RUNNING.
    pub robot_mode: i32,
    /// 1 = NORMAL.
    pub safety_mode: i32,
    pub safety_status: i32,
    /// 2 = PLAYING.
    pub runtime_state: u32,
}

impl Default for ControllerState {
    fn default() -> Self {
        ControllerState { q: [0.0; 6], qd: [0.0; 6], target_q: [0.0; 6], tcp: [0.0; 6], tcp_speed: [0.0; 6], robot_mode: 7, safety_mode: 1, safety_status: 1, runtime_state: 2 }
    }
}

#[derive(Default)]
pub(crate) struct Shared {
    state: Mutex<ControllerState>,
    /// Output registers written by the emulated program.
    outputs: Mutex<HashMap<String, Value>>,
    program: Mutex<Option<crate::real::script::ProgramLog>>,
    inputs: Mutex<HashMap<String, Value>>,
    /// Input variable → the client holding it (a second client gets IN_USE).
    owners: Mutex<HashMap<String, u64>>,
    pub(crate) errors: Mutex<Vec<String>>,
    packages_sent: AtomicU64,
    probe: Mutex<Option<Probe>>,
}

/// Latency probe: when each state package left, and how long after it the input package that
/// echoes its timestamp in the probe register arrived.
struct Probe {
    register: String,
    sent: HashMap<u64, Instant>,
    latencies: Vec<f64>,
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicking client thread must not take the controller down with it.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

pub struct Emulator {
    addr: SocketAddr,
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Emulator {
    /// Listens on `bind` (e.g. `127.0.0.1:30004`, or port 0 for any free port).
    pub fn start(bind: &str) -> Result<Emulator> {
        let listener = TcpListener::bind(bind).map_err(|e| Error::Runtime(format!("rtde emulator: cannot listen on {bind}: {e}")))?;
        let addr = listener.local_addr().map_err(|e| Error::Runtime(format!("rtde emulator: {e}")))?;
        listener.set_nonblocking(true).map_err(|e| Error::Runtime(format!("rtde emulator: {e}")))?;
        let shared = Arc::new(Shared::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (sh, st) = (shared.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut next_id = 0u64;
            while !st.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((sock, _)) => {
                        next_id += 1;
                        let (sh, st, id) = (sh.clone(), st.clone(), next_id);
                        std::thread::spawn(move || {
                            if let Err(e) = serve(sock, &sh, &st, id) {
                                lock(&sh.errors).push(format!("client {id}: {e}"));
                            }
                            lock(&sh.owners).retain(|_, o| *o != id);
                        });
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => std::thread::sleep(Duration::from_millis(5)),
                    Err(e) => lock(&sh.errors).push(format!("accept: {e}")),
                }
            }
        });
        Ok(Emulator { addr, shared, stop, thread: Some(thread) })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn set_state(&self, f: impl FnOnce(&mut ControllerState)) {
        f(&mut lock(&self.shared.state));
    }

    pub fn state(&self) -> ControllerState {
        lock(&self.shared.state).clone()
    }

    /// The last value a client wrote to input variable `name`.
    pub fn input(&self, name: &str) -> Option<Value> {
        lock(&self.shared.inputs).get(name).cloned()
    }

    /// Errors of dropped clients, oldest first.
    pub fn errors(&self) -> Vec<String> {
        lock(&self.shared.errors).clone()
    }

    /// From now on, measure the time from each state package to the input package whose
    /// `register` (a double input register) carries that package's timestamp.
    pub fn enable_probe(&self, register: &str) {
        *lock(&self.shared.probe) = Some(Probe { register: register.into(), sent: HashMap::new(), latencies: Vec::new() });
    }

    /// Seconds from state package to echoing command, in arrival order.
    pub fn probe_latencies(&self) -> Vec<f64> {
        lock(&self.shared.probe).as_ref().map(|p| p.latencies.clone()).unwrap_or_default()
    }

    pub fn packages_sent(&self) -> u64 {
        self.shared.packages_sent.load(Ordering::Relaxed)
    }

    /// What the emulated control program did, once it has ended.
    pub fn program_log(&self) -> Option<crate::real::script::ProgramLog> {
        lock(&self.shared.program).clone()
    }

    pub fn handle(&self) -> Handle {
        Handle { shared: self.shared.clone(), stop: self.stop.clone() }
    }
}

/// A cheap handle on the emulator's state for its worker threads.
#[derive(Clone)]
pub struct Handle {
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
}

impl Handle {
    pub fn input(&self, name: &str) -> Option<Value> {
        lock(&self.shared.inputs).get(name).cloned()
    }

    pub fn set_state(&self, f: impl FnOnce(&mut ControllerState)) {
        f(&mut lock(&self.shared.state));
    }

    pub fn set_output(&self, name: &str, v: Value) {
        lock(&self.shared.outputs).insert(name.to_string(), v);
    }

    pub fn output(&self, name: &str) -> Option<Value> {
        lock(&self.shared.outputs).get(name).cloned()
    }

    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    pub(crate) fn shared(&self) -> &Shared {
        &self.shared
    }

    pub(crate) fn record_program(&self, log: crate::real::script::ProgramLog) {
        *lock(&self.shared.program) = Some(log);
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn output_value(name: &str, t: VarType, s: &ControllerState, inputs: &HashMap<String, Value>, outputs: &HashMap<String, Value>, timestamp: f64) -> Value {
    match name {
        "timestamp" => Value::Double(timestamp),
        "actual_q" => Value::Vector6d(s.q),
        "actual_qd" | "target_qd" => Value::Vector6d(s.qd),
        "target_q" => Value::Vector6d(s.target_q),
        "actual_TCP_pose" | "target_TCP_pose" => Value::Vector6d(s.tcp),
        "actual_TCP_speed" | "target_TCP_speed" => Value::Vector6d(s.tcp_speed),
        "robot_mode" => Value::Int32(s.robot_mode),
        "safety_mode" => Value::Int32(s.safety_mode),
        "safety_status" => Value::Int32(s.safety_status),
        "runtime_state" => Value::Uint32(s.runtime_state),
        "speed_scaling" | "target_speed_fraction" => Value::Double(1.0),
        // Input registers read back what clients wrote.
        n if n.starts_with("input_") => inputs.get(n).cloned().unwrap_or_else(|| Value::zero(t)),
        n if n.starts_with("output_") => outputs.get(n).cloned().unwrap_or_else(|| Value::zero(t)),
        _ => Value::zero(t),
    }
}

fn read_string(p: &[u8]) -> String {
    String::from_utf8_lossy(p).into_owned()
}

struct Stream {
    recipe: Recipe,
    period: Duration,
}

/// One client's session: requests answered in order; once started, a streaming thread sends
/// the output recipe's data packages at its frequency with drift-free deadlines.
fn serve(sock: TcpStream, sh: &Arc<Shared>, stop: &Arc<AtomicBool>, id: u64) -> std::result::Result<(), String> {
    sock.set_nodelay(true).map_err(|e| e.to_string())?;
    sock.set_read_timeout(Some(Duration::from_millis(20))).map_err(|e| e.to_string())?;
    let writer = Arc::new(Mutex::new(sock.try_clone().map_err(|e| e.to_string())?));
    let send = |p: Package| -> std::result::Result<(), String> { lock(&writer).write_all(&p.encode()).map_err(|e| e.to_string()) };
    let mut reader = sock;
    let mut dec = Decoder::default();
    let mut outputs: Vec<Stream> = Vec::new();
    let mut inputs: HashMap<u8, Recipe> = HashMap::new();
    let streaming = Arc::new(AtomicBool::new(false));
    let session_end = Arc::new(AtomicBool::new(false));
    let mut streamer: Option<JoinHandle<()>> = None;
    let mut buf = [0u8; 4096];
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        match reader.read(&mut buf) {
            Ok(0) => break Ok(()),
            Ok(n) => dec.feed(&buf[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => continue,
            Err(e) => break Err(e.to_string()),
        }
        let mut step = || -> std::result::Result<bool, String> {
            while let Some(p) = dec.next().map_err(|e| e.to_string())? {
                match p.kind {
                    Kind::RequestProtocolVersion => {
                        let v = p.payload.get(..2).map(|b| u16::from_be_bytes([b[0], b[1]])).ok_or("V without a version")?;
                        send(Package::new(Kind::RequestProtocolVersion, vec![(v == PROTOCOL_VERSION || v == 1) as u8]))?;
                    }
                    Kind::GetUrcontrolVersion => {
                        let mut pl = Vec::new();
                        for x in [5u32, 15, 0, 0] {
                            pl.extend(x.to_be_bytes());
                        }
                        send(Package::new(Kind::GetUrcontrolVersion, pl))?;
                    }
                    Kind::SetupOutputs => {
                        let hz = p.payload.get(..8).map(|b| f64::from_be_bytes(crate::real::rtde::be_bytes(b))).ok_or("O without a frequency")?;
                        // ur_rtde ends the list with a comma; the controller ignores empty names.
                        let names: Vec<String> = read_string(&p.payload[8..]).split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect();
                        let types: Vec<Option<VarType>> = names.iter().map(|n| vars::output_type(n)).collect();
                        let answer: Vec<&str> = types.iter().map(|t| t.map_or("NOT_FOUND", |t| t.name())).collect();
                        let ok = types.iter().all(|t| t.is_some()) && hz > 0.0 && hz <= 500.0;
                        let rid = if ok { outputs.len() as u8 + 1 } else { 0 };
                        if ok {
                            outputs.push(Stream { recipe: Recipe { id: rid, names: names.clone(), types: types.into_iter().flatten().collect() }, period: Duration::from_secs_f64(1.0 / hz) });
                        }
                        let mut pl = vec![rid];
                        pl.extend(answer.join(",").as_bytes());
                        send(Package::new(Kind::SetupOutputs, pl))?;
                    }
                    Kind::SetupInputs => {
                        let names: Vec<String> = read_string(&p.payload).split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect();
                        let mut owners = lock(&sh.owners);
                        let answer: Vec<String> = names
                            .iter()
                            .map(|n| match vars::input_type(n) {
                                None => "NOT_FOUND".to_string(),
                                Some(_) if owners.get(n).is_some_and(|o| *o != id) => "IN_USE".to_string(),
                                Some(t) => t.name().to_string(),
                            })
                            .collect();
                        let ok = answer.iter().all(|a| a != "NOT_FOUND" && a != "IN_USE");
                        let rid = if ok { 128 + inputs.len() as u8 } else { 0 };
                        if ok {
                            for n in &names {
                                owners.insert(n.clone(), id);
                            }
                            let types = names.iter().filter_map(|n| vars::input_type(n)).collect();
                            inputs.insert(rid, Recipe { id: rid, names: names.clone(), types });
                        }
                        let mut pl = vec![rid];
                        pl.extend(answer.join(",").as_bytes());
                        send(Package::new(Kind::SetupInputs, pl))?;
                    }
                    Kind::Start => {
                        let ok = !outputs.is_empty();
                        send(Package::new(Kind::Start, vec![ok as u8]))?;
                        if ok && !streaming.swap(true, Ordering::SeqCst) && streamer.is_none() {
                            let s = outputs.last().map(|s| (s.recipe.clone(), s.period)).ok_or("no output recipe")?;
                            let (sh, w, on, end) = (sh.clone(), writer.clone(), streaming.clone(), session_end.clone());
                            streamer = Some(std::thread::spawn(move || stream(s.0, s.1, &sh, &w, &on, &end)));
                        }
                    }
                    Kind::Pause => {
                        streaming.store(false, Ordering::SeqCst);
                        send(Package::new(Kind::Pause, vec![1]))?;
                    }
                    Kind::DataPackage => {
                        let rid = *p.payload.first().ok_or("empty data package")?;
                        let r = inputs.get(&rid).ok_or_else(|| format!("data package for unknown input recipe {rid}"))?;
                        let values = r.decode(&p.payload).map_err(|e| e.to_string())?;
                        if let Some(probe) = lock(&sh.probe).as_mut()
                            && let Some(Value::Double(ts)) = r.names.iter().position(|n| *n == probe.register).map(|i| values[i].clone())
                            && let Some(t) = probe.sent.remove(&ts.to_bits())
                        {
                            probe.latencies.push(t.elapsed().as_secs_f64());
                        }
                        let mut store = lock(&sh.inputs);
                        for (n, v) in r.names.iter().zip(values) {
                            store.insert(n.clone(), v);
                        }
                    }
                    Kind::TextMessage => {}
                }
            }
            Ok(true)
        };
        if let Err(e) = step() {
            break Err(e);
        }
    };
    session_end.store(true, Ordering::SeqCst);
    if let Some(t) = streamer {
        let _ = t.join();
    }
    result
}

fn stream(recipe: Recipe, period: Duration, sh: &Shared, w: &Mutex<TcpStream>, on: &AtomicBool, end: &AtomicBool) {
    let t0 = Instant::now();
    let mut seq: u64 = 0;
    while !end.load(Ordering::SeqCst) {
        let deadline = t0 + period * (seq as u32 + 1);
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        seq += 1;
        if !on.load(Ordering::SeqCst) {
            continue;
        }
        let values: Vec<Value> = {
            let s = lock(&sh.state);
            let inputs = lock(&sh.inputs);
            let outputs = lock(&sh.outputs);
            let ts = seq as f64 * period.as_secs_f64();
            recipe.names.iter().zip(&recipe.types).map(|(n, t)| output_value(n, *t, &s, &inputs, &outputs, ts)).collect()
        };
        let Ok(p) = recipe.encode(&values) else { return };
        if let Some(probe) = lock(&sh.probe).as_mut() {
            let ts = seq as f64 * period.as_secs_f64();
            probe.sent.insert(ts.to_bits(), Instant::now());
            // Packages nobody answered are forgotten after a second.
            if probe.sent.len() > 1000 {
                let old = Instant::now() - Duration::from_secs(1);
                probe.sent.retain(|_, t| *t > old);
            }
        }
        if lock(w).write_all(&p.encode()).is_err() {
            return;
        }
        sh.packages_sent.fetch_add(1, Ordering::Relaxed);
    }
}
