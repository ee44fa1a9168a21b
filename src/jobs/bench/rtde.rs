//! `bench --suite rtde`: on loopback, the time from a state package leaving the (emulated)
//! controller to the command computed from it arriving back (the client decodes the package,
//! runs the safety check and sends the target with the package's timestamp in a probe
//! register), the sustained rate at which that loop keeps up with a 500 Hz stream, and how far
//! behind the controller's own clock the state packages arrive (the stream's lag).

use std::time::{Duration, Instant};

use crate::jobs::bench::Figure;
use crate::types::Action;
use crate::error::Result;
use crate::real::client::Client;
use crate::real::emulator::Emulator;
use crate::real::rtde::Value;
use crate::real::safety::{Limits, check};
use crate::real::{iso_from_rtde, rtde_pose, script};

const PROBE: &str = "input_double_register_23";

pub fn rtde_latency(robot: &crate::sim::Robot, seconds: f64) -> Result<Vec<Figure>> {
    let emu = Emulator::start("127.0.0.1:0")?;
    let home: [f64; 6] = std::array::from_fn(|k| robot.home().get(k).copied().unwrap_or(0.0));
    let tcp = rtde_pose(&robot.tcp(&home));
    emu.set_state(|s| {
        s.q = home;
        s.tcp = tcp;
    });
    emu.enable_probe(PROBE);
    let mut c = Client::connect(&emu.addr().to_string(), Duration::from_secs(2))?;
    c.negotiate()?;
    let outputs = c.setup_outputs(&["timestamp", "actual_TCP_pose", "actual_q", "robot_mode", "safety_status"], 500.0)?;
    let mut names: Vec<&str> = script::TARGET_REGISTERS.to_vec();
    names.extend([script::COUNTER_REGISTER, script::MODE_REGISTER, PROBE]);
    let inputs = c.setup_inputs(&names)?;
    let stream = c.start(outputs)?;
    let limits = Limits::from_robot(&robot.config);
    let action = Action { ee_delta: [0.001, 0.0, -0.001, 0.0, 0.0, 0.01], gripper: 0.0 };
    let (mut last, mut sent, mut counter) = (0u64, 0u64, 0i32);
    // Lag: arrival time minus the controller's timestamp, both from the first package seen.
    let (mut first, mut max_lag_ms, mut late) = (None::<(Instant, f64)>, 0.0f64, 0usize);
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds {
        let Some(s) = stream.latest()? else {
            std::thread::sleep(Duration::from_micros(50));
            continue;
        };
        if s.count == last {
            std::thread::sleep(Duration::from_micros(50));
            continue;
        }
        last = s.count;
        let (Some(Value::Double(ts)), Some(Value::Vector6d(pose))) = (s.values.first(), s.values.get(1)) else { continue };
        let (r0, ts0) = *first.get_or_insert((s.received, *ts));
        let lag_ms = (s.received.duration_since(r0).as_secs_f64() - (ts - ts0)) * 1e3;
        max_lag_ms = max_lag_ms.max(lag_ms);
        late += usize::from(lag_ms > 10.0);
        let target = check(&limits, &iso_from_rtde(pose), &action).map(|c| rtde_pose(&c.target)).unwrap_or(*pose);
        counter = counter.wrapping_add(1);
        let mut v: Vec<Value> = target.iter().map(|&x| Value::Double(x)).collect();
        v.extend([Value::Int32(counter), Value::Int32(0), Value::Double(*ts)]);
        stream.send_inputs(&inputs, &v)?;
        sent += 1;
    }
    let wall = t0.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(50));
    let received = stream.received();
    drop(stream);
    let mut lat: Vec<f64> = emu.probe_latencies().into_iter().map(|s| s * 1e3).collect();
    lat.sort_by(f64::total_cmp);
    let pct = |p: f64| lat.get(((p * (lat.len().max(1) - 1) as f64).round() as usize).min(lat.len().saturating_sub(1))).copied().unwrap_or(f64::NAN);
    let packages = emu.packages_sent();
    let detail = format!("{:.0} s on loopback at 500 Hz: {packages} state packages sent, {received} received, {sent} commands sent, {} matched", wall, lat.len());
    Ok(vec![
        Figure::at_most("rtde_state_to_command_median_ms", pct(0.5), "ms", None, detail.clone()),
        Figure::at_most("rtde_state_to_command_p99_ms", pct(0.99), "ms", None, detail.clone()),
        Figure::at_most("rtde_state_to_command_max_ms", lat.last().copied().unwrap_or(f64::NAN), "ms", None, detail.clone()),
        Figure::at_least("rtde_sustained_command_rate_hz", sent as f64 / wall, "Hz", Some(500.0 * 0.99), detail.clone()),
        Figure::at_most("rtde_stream_lag_max_ms", max_lag_ms, "ms", None, detail.clone()),
        Figure::at_most("rtde_stream_packages_over_10ms_late", late as f64, "packages", Some(0.0), detail),
    ])
}
