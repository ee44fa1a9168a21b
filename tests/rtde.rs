//! The RTDE client against the emulated controller on loopback.

use std::time::{Duration, Instant};

use afford2act::real::client::Client;
use afford2act::real::emulator::Emulator;
use afford2act::real::rtde::{Value, VarType};

fn connect(emu: &Emulator) -> Client {
    let mut c = Client::connect(&emu.addr().to_string(), Duration::from_secs(2)).unwrap();
    c.negotiate().unwrap();
    c
}

#[test]
fn negotiation_recipes_and_inputs_round_trip_every_input_type() {
    let emu = Emulator::start("127.0.0.1:0").unwrap();
    emu.set_state(|s| {
        s.q = [0.1, -1.2, 1.3, -0.4, 0.5, 0.6];
        s.tcp = [-0.3, -0.1, 0.25, 3.1, 0.0, 0.1];
    });
    let mut c = connect(&emu);
    assert_eq!(c.controller_version().unwrap()[0], 5);
    let out = c.setup_outputs(&["timestamp", "actual_q", "actual_TCP_pose", "robot_mode", "safety_status", "runtime_state", "actual_digital_input_bits", "joint_mode", "actual_tool_accelerometer", "input_int_register_24", "input_double_register_24", "input_bit_register_64", "tool_output_mode"], 125.0).unwrap();
    assert_eq!(
        out.types,
        vec![VarType::Double, VarType::Vector6d, VarType::Vector6d, VarType::Int32, VarType::Int32, VarType::Uint32, VarType::Uint64, VarType::Vector6Int32, VarType::Vector3d, VarType::Int32, VarType::Double, VarType::Bool, VarType::Uint8]
    );
    let inp = c.setup_inputs(&["input_int_register_24", "input_double_register_24", "input_bit_register_64", "input_bit_registers0_to_31", "standard_digital_output", "external_force_torque"]).unwrap();
    let s = c.start(out).unwrap();
    let values = vec![Value::Int32(-77), Value::Double(0.125), Value::Bool(true), Value::Uint32(0xF0F0_0001), Value::Uint8(9), Value::Vector6d([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])];
    s.send_inputs(&inp, &values).unwrap();
    let t = Instant::now();
    loop {
        let v = s.latest().unwrap();
        if let Some(v) = v.filter(|v| v.values[9] == Value::Int32(-77)) {
            assert_eq!(v.values[1], Value::Vector6d([0.1, -1.2, 1.3, -0.4, 0.5, 0.6]));
            assert_eq!(v.values[2], Value::Vector6d([-0.3, -0.1, 0.25, 3.1, 0.0, 0.1]));
            assert_eq!(v.values[3], Value::Int32(7));
            assert_eq!(v.values[10], Value::Double(0.125));
            assert_eq!(v.values[11], Value::Bool(true));
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(2), "inputs never came back");
        std::thread::sleep(Duration::from_millis(2));
    }
    for (n, v) in inp.names.iter().zip(&values) {
        assert_eq!(emu.input(n).as_ref(), Some(v), "{n}");
    }
}

#[test]
fn unknown_and_taken_variables_are_named() {
    let emu = Emulator::start("127.0.0.1:0").unwrap();
    let mut a = connect(&emu);
    let e = a.setup_outputs(&["actual_q", "actual_banana"], 125.0).unwrap_err().to_string();
    assert!(e.contains("'actual_banana'") && e.contains("NOT_FOUND"), "{e}");
    a.setup_inputs(&["input_double_register_0"]).unwrap();
    let mut b = connect(&emu);
    let e = b.setup_inputs(&["input_double_register_0"]).unwrap_err().to_string();
    assert!(e.contains("'input_double_register_0'") && e.contains("IN_USE"), "{e}");
}

#[test]
fn streams_at_500_hz_for_10_s_without_a_dropped_package() {
    let emu = Emulator::start("127.0.0.1:0").unwrap();
    let mut c = connect(&emu);
    let out = c.setup_outputs(&["timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "actual_TCP_speed", "robot_mode", "safety_status", "runtime_state"], 500.0).unwrap();
    let s = c.start(out).unwrap();
    let start = Instant::now();
    let (mut last_count, mut last_ts, mut first_ts, mut gaps) = (0u64, None::<f64>, None::<f64>, 0usize);
    // Poll faster than the stream: between two polled samples the controller's timestamps must
    // advance by exactly one period per package counted (a dropped package leaves a gap), so
    // the check covers every package whatever share of them the poll sees. How late packages
    // arrive, and how many a poll sees, are timing figures, measured by `bench --suite rtde`
    // (rtde_stream_lag_max_ms), not here: on a loaded 2-core CI machine the test threads
    // themselves are descheduled for milliseconds.
    while start.elapsed() < Duration::from_secs(10) {
        if let Some(v) = s.latest().unwrap().filter(|v| v.count != last_count) {
            let Value::Double(ts) = v.values[0] else { panic!("timestamp type") };
            if let Some(prev) = last_ts {
                let missed = ((ts - prev) / 0.002).round() as i64 - (v.count - last_count) as i64;
                gaps += missed.max(0) as usize;
            }
            last_count = v.count;
            last_ts = Some(ts);
            first_ts.get_or_insert(ts);
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let received = s.received();
    assert!((4_900..=5_100).contains(&received), "{received} packages in 10 s");
    // The polled samples span the stream, so the gap check above covered all of it.
    let span = last_ts.zip(first_ts).map_or(0.0, |(l, f)| l - f);
    assert!(span > 9.0, "the polled samples span {span} s of the controller's clock");
    assert_eq!(gaps, 0, "dropped packages");
}

#[test]
fn garbage_on_the_port_drops_that_client_and_the_emulator_keeps_serving() {
    use std::io::Write;
    let emu = Emulator::start("127.0.0.1:0").unwrap();
    let mut good = connect(&emu);
    let out = good.setup_outputs(&["timestamp"], 100.0).unwrap();
    let s = good.start(out).unwrap();
    for junk in [&b"\xff\xff\xffhello"[..], b"\x00\x01", b"\x00\x05zzz", b"\x00\x04V"] {
        let mut bad = std::net::TcpStream::connect(emu.addr()).unwrap();
        bad.write_all(junk).unwrap();
        drop(bad);
    }
    std::thread::sleep(Duration::from_millis(300));
    let before = s.received();
    std::thread::sleep(Duration::from_millis(200));
    assert!(s.received() > before + 10, "the good client stopped receiving");
    let errors = emu.errors();
    assert!(errors.iter().any(|e| e.contains("package size")), "{errors:?}");
    assert!(errors.iter().any(|e| e.contains("unknown package type")), "{errors:?}");
    // A new client still negotiates.
    connect(&emu).controller_version().unwrap();
}

mod program {
    use super::*;
    use afford2act::real::script::{self, COUNTER_REGISTER, MODE_REGISTER, STATE_REGISTER, ServoParams, TARGET_REGISTERS};
    use std::io::Write;

    /// The emulated program's settings: a 200 ms watchdog instead of the shipped 50 ms. The
    /// program's loop and this test's command loop are threads of one process, and a 2-core
    /// machine running the other tests deschedules them for tens of ms (stop 48's CI: a 10 ms
    /// sleep between commands overran the 50 ms watchdog, and a stop came 100.7 ms after a
    /// drop). The logic tested, a stop once the counter stalls past the watchdog, is the same.
    fn params() -> ServoParams {
        ServoParams { watchdog: 0.2, ..ServoParams::default() }
    }

    /// An emulator running the control program, and a client streaming its state at 500 Hz.
    fn running() -> (Emulator, afford2act::real::client::Streaming, afford2act::real::rtde::Recipe, std::net::SocketAddr) {
        let emu = Emulator::start("127.0.0.1:0").unwrap();
        emu.set_state(|s| s.tcp = [-0.3, -0.1, 0.3, 3.14159, 0.0, 0.0]);
        let secondary = emu.serve_program("127.0.0.1:0", params(), 0.25, None).unwrap();
        let mut c = connect(&emu);
        let mut names: Vec<&str> = TARGET_REGISTERS.to_vec();
        names.extend([COUNTER_REGISTER, MODE_REGISTER]);
        let inp = c.setup_inputs(&names).unwrap();
        let out = c.setup_outputs(&["timestamp", "actual_TCP_pose", STATE_REGISTER], 500.0).unwrap();
        let s = c.start(out).unwrap();
        let mut sec = std::net::TcpStream::connect(secondary).unwrap();
        sec.write_all(script::program(&params()).as_bytes()).unwrap();
        (emu, s, inp, secondary)
    }

    fn command(s: &afford2act::real::client::Streaming, inp: &afford2act::real::rtde::Recipe, target: [f64; 6], counter: i32, mode: i32) {
        let mut v: Vec<Value> = target.iter().map(|&x| Value::Double(x)).collect();
        v.extend([Value::Int32(counter), Value::Int32(mode)]);
        s.send_inputs(inp, &v).unwrap();
    }

    #[test]
    fn the_program_servos_to_targets_and_the_watchdog_stops_a_stalled_agent() {
        let (emu, s, inp, _) = running();
        let target = [-0.25, -0.1, 0.3, 3.14159, 0.0, 0.0];
        let mut last = Instant::now();
        for k in 0..40 {
            command(&s, &inp, target, k + 1, 1);
            last = Instant::now();
            std::thread::sleep(Duration::from_millis(10));
        }
        // 0.4 s at ≤ 0.25 m/s: the 5 cm move is done (RTDE shows the emulated TCP there).
        let v = s.latest().unwrap().unwrap();
        let Value::Vector6d(p) = v.values[1] else { panic!() };
        assert!((p[0] + 0.25).abs() < 2e-3, "tcp x {}", p[0]);
        assert_eq!(v.values[2], Value::Int32(1), "program running");
        // The agent stalls: the stop must come once the watchdog runs out (with room for the
        // scheduler, see `params`).
        let wd = params().watchdog;
        while !script::is_stopped(&emu) {
            assert!(last.elapsed().as_secs_f64() < wd + 0.3, "not stopped {:?} after the last command", last.elapsed());
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(20));
        let log = emu.program_log().expect("program ended");
        assert!(log.watchdog_stop_after.is_some_and(|t| (wd..wd + 0.3).contains(&t)), "{log:?}");
        assert_eq!(emu.state().tcp_speed, [0.0; 6]);
    }

    #[test]
    fn a_dropped_connection_stops_the_arm_by_the_watchdog() {
        let (emu, s, inp, _) = running();
        for k in 0..10 {
            command(&s, &inp, [-0.3, -0.05, 0.3, 3.14159, 0.0, 0.0], k + 1, 1);
            std::thread::sleep(Duration::from_millis(10));
        }
        let t = Instant::now();
        drop(s);
        // The program's watchdog stops it (see `params` for the margin on the wall clock), and
        // the stop must be the watchdog's.
        while !script::is_stopped(&emu) {
            assert!(t.elapsed().as_secs_f64() < params().watchdog + 0.3, "not stopped {:?} after the drop", t.elapsed());
            std::thread::sleep(Duration::from_millis(1));
        }
        let log = emu.program_log().expect("the program ran");
        assert!(log.watchdog_stop_after.is_some_and(|s| s > params().watchdog), "not stopped by the watchdog: {:?}", log.watchdog_stop_after);
    }

    #[test]
    fn the_stop_mode_stops_at_once_and_other_programs_are_refused() {
        let (emu, s, inp, secondary) = running();
        let mut other = std::net::TcpStream::connect(secondary).unwrap();
        other.write_all(b"def foo():\n  movej([0,0,0,0,0,0])\nend\n").unwrap();
        drop(other);
        command(&s, &inp, [-0.3, -0.1, 0.3, 3.14159, 0.0, 0.0], 1, 1);
        std::thread::sleep(Duration::from_millis(20));
        let t = Instant::now();
        command(&s, &inp, [-0.3, -0.1, 0.3, 3.14159, 0.0, 0.0], 2, 2);
        // At once: well inside the watchdog, with the scheduler's room (see `params`).
        while !script::is_stopped(&emu) {
            assert!(t.elapsed().as_secs_f64() < params().watchdog, "not stopped {:?} after the stop mode", t.elapsed());
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(10));
        assert!(emu.program_log().unwrap().stopped_by_mode);
        std::thread::sleep(Duration::from_millis(250));
        assert!(emu.errors().iter().any(|e| e.contains("not the afford2act_servo program")), "{:?}", emu.errors());
        assert!(script::program(&ServoParams::default()).contains("servoj(get_inverse_kin(target"));
    }
}

/// ur-rtde (PyPI 1.6.5, installed by scripts/setup.sh) asks for every variable it knows, at
/// 500 Hz, on the fixed port 30004; it must read what `rtde-sim` serves.
#[test]
fn the_ur_rtde_python_client_reads_the_emulated_robot() {
    use std::io::BufRead;
    let robot = afford2act::sim::Robot::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur3e.toml")).unwrap();
    let home = robot.home().to_vec();
    let tcp = afford2act::real::rtde_pose(&robot.tcp(&home));
    let mut sim = std::process::Command::new(env!("CARGO_BIN_EXE_afford2act"))
        .args(["rtde-sim", "--robot", &format!("{}/robots/ur3e.toml", env!("CARGO_MANIFEST_DIR")), "--secondary-port", "0", "--seconds", "30"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(sim.stdout.take().unwrap()).read_line(&mut line).unwrap();
    assert!(line.contains("RTDE on 127.0.0.1:30004"), "{line}");
    let py = "import json, rtde_receive\nr = rtde_receive.RTDEReceiveInterface('127.0.0.1')\nprint(json.dumps({'q': r.getActualQ(), 'tcp': r.getActualTCPPose(), 'mode': r.getRobotMode()}))\nr.disconnect()\n";
    let out = std::process::Command::new("python3").args(["-c", py]).output().expect("python3");
    let _ = sim.kill();
    let _ = sim.wait();
    assert!(out.status.success(), "ur-rtde failed (run ./scripts/setup.sh to install it): {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let q: Vec<f64> = serde_json::from_value(v["q"].clone()).unwrap();
    let p: Vec<f64> = serde_json::from_value(v["tcp"].clone()).unwrap();
    // The wire carries exact doubles; the 1e-12 allows for the JSON hop back from Python.
    assert!(q.iter().zip(&home).all(|(a, b)| (a - b).abs() < 1e-12), "{q:?} vs {home:?}");
    assert!(p.iter().zip(&tcp).all(|(a, b)| (a - b).abs() < 1e-12), "{p:?} vs {tcp:?}");
    assert_eq!(v["mode"], 7);
}
