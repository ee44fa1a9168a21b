//! Where a table or a figure came from: the commit, the machine (CPU model and the SIMD
//! features the CPU offers, which candle's and gemm's kernels dispatch on at run time), the
//! render adapter and driver, and the versions of the crates that compute the numbers.
//! Training results differ between CPUs whose kernels take different SIMD paths (an AVX-512
//! Xeon against an AVX2 EPYC), so a record compares bit for bit only on the same CPU family.
//! The model name alone does not identify a CPU (VMs named "AMD EPYC" have been AVX2-only and
//! AVX-512 parts), so the CPU's family, model and stepping and its cache sizes (which `gemm`
//! sizes its blocking from) are recorded too.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    pub os: String,
    pub profile: String,
}

pub fn machine() -> Machine {
    machine_from(&std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default())
}

/// The machine, its CPU's name read from a `/proc/cpuinfo` text.
fn machine_from(cpuinfo: &str) -> Machine {
    Machine {
        cpu: cpuinfo_field(cpuinfo, "model name").unwrap_or_else(|| "unknown".into()),
        cores: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        os: std::env::consts::OS.into(),
        profile: env!("A2A_BUILD_PROFILE").into(),
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Provenance {
    pub commit: String,
    pub cpu: String,
    pub cores: usize,
    /// The SIMD extensions the CPU reports (the widest is what the matrix kernels use).
    pub simd: Vec<String>,
    /// `family F model M stepping S` from `/proc/cpuinfo` (empty where unknown, and in records
    /// written before stop 44).
    #[serde(default)]
    pub cpu_id: String,
    /// The first core's cache sizes (`L1d 48K L2 1024K L3 32768K`; empty where unknown).
    #[serde(default)]
    pub caches: String,
    pub os: String,
    pub profile: String,
    /// The wgpu adapter and driver that rendered the frames (`none` where nothing rendered).
    pub adapter: String,
    /// Versions of the crates that compute the numbers, from `Cargo.lock`.
    pub crates: BTreeMap<String, String>,
}

impl Provenance {
    /// The same CPU model, SIMD set and render adapter, and where both records know them the
    /// same CPU id and caches: records should then match bit for bit.
    pub fn same_platform(&self, other: &Provenance) -> bool {
        let agree = |a: &str, b: &str| a.is_empty() || b.is_empty() || a == b;
        self.cpu == other.cpu && self.simd == other.simd && self.adapter == other.adapter && agree(&self.cpu_id, &other.cpu_id) && agree(&self.caches, &other.caches)
    }
}

/// The first CPU's value of `name` in a `/proc/cpuinfo` text (`name : value` lines).
fn cpuinfo_field(cpuinfo: &str, name: &str) -> Option<String> {
    let line = cpuinfo.lines().find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))?;
    Some(line.split(':').nth(1).unwrap_or("").trim().to_string())
}

/// `family F model M stepping S` of the first CPU in a `/proc/cpuinfo` text (empty if absent).
pub fn cpu_id(cpuinfo: &str) -> String {
    let field = |name| cpuinfo_field(cpuinfo, name);
    match (field("cpu family"), field("model"), field("stepping")) {
        (Some(f), Some(m), Some(st)) => format!("family {f} model {m} stepping {st}"),
        _ => String::new(),
    }
}

/// The data and unified cache sizes of one CPU's `cache` directory in sysfs (`index*/level`,
/// `type`, `size`), by level: `L1d 48K L2 1024K L3 32768K` (empty if none is readable).
pub fn caches(dir: &std::path::Path) -> String {
    let read = |p: std::path::PathBuf| std::fs::read_to_string(p).ok().map(|s| s.trim().to_string());
    let mut found: Vec<(String, String)> = Vec::new();
    for i in 0..8 {
        let d = dir.join(format!("index{i}"));
        let (Some(level), Some(kind), Some(size)) = (read(d.join("level")), read(d.join("type")), read(d.join("size"))) else { continue };
        let name = match kind.as_str() {
            "Data" => format!("L{level}d"),
            "Unified" => format!("L{level}"),
            _ => continue,
        };
        found.push((name, size));
    }
    found.sort();
    found.iter().map(|(n, s)| format!("{n} {s}")).collect::<Vec<_>>().join(" ")
}

/// The SIMD features this CPU offers, of those the numeric kernels dispatch on.
pub fn simd_features() -> Vec<String> {
    let mut out = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        macro_rules! probe {
            ($($f:tt),*) => {
                $(if std::arch::is_x86_feature_detected!($f) { out.push($f.to_string()); })*
            };
        }
        probe!("sse4.2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512vl", "avx512vnni");
    }
    #[cfg(target_arch = "aarch64")]
    {
        if std::arch::is_aarch64_feature_detected!("neon") {
            out.push("neon".to_string());
        }
    }
    out
}

/// The crates whose versions a result depends on, read from the `Cargo.lock` the binary was
/// built with.
const TRACKED: [&str; 8] = ["rapier3d", "parry3d", "nalgebra", "wgpu", "candle-core", "candle-nn", "gemm", "tokenizers"];

pub fn crate_versions() -> BTreeMap<String, String> {
    let lock = include_str!("../../Cargo.lock");
    let mut out = BTreeMap::new();
    let mut name: Option<&str> = None;
    for line in lock.lines() {
        if let Some(n) = line.strip_prefix("name = ") {
            name = Some(n.trim_matches('"'));
        } else if let (Some(v), Some(n)) = (line.strip_prefix("version = "), name.take()) {
            if TRACKED.contains(&n) {
                out.insert(n.to_string(), v.trim_matches('"').to_string());
            }
        }
    }
    out.insert("afford2act".into(), env!("CARGO_PKG_VERSION").into());
    out
}

/// The checkout's commit, marked `+uncommitted` when the sources differ from it (the numbers
/// then come from code no commit holds).
fn commit() -> String {
    let head = crate::policy::checkpoint::git_commit();
    let dirty = std::process::Command::new("git")
        .args(["status", "--porcelain", "--untracked-files=no", "--", "src", "Cargo.toml", "Cargo.lock"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .is_some_and(|o| !o.stdout.is_empty());
    if dirty { format!("{head}+uncommitted") } else { head }
}

/// This run's provenance; `adapter` is the renderer's description (`Renderer::adapter`).
pub fn current(adapter: Option<String>) -> Provenance {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let m = machine_from(&cpuinfo);
    Provenance {
        commit: commit(),
        cpu: m.cpu,
        cores: m.cores,
        simd: simd_features(),
        cpu_id: cpu_id(&cpuinfo),
        caches: caches(std::path::Path::new("/sys/devices/system/cpu/cpu0/cache")),
        os: m.os,
        profile: m.profile,
        adapter: adapter.unwrap_or_else(|| "none".into()),
        crates: crate_versions(),
    }
}

/// This run's provenance with the adapter a default renderer gets here.
pub fn rendering() -> Provenance {
    current(crate::render::Renderer::new(crate::render::Backend::Auto).ok().map(|r| r.adapter_and_driver()))
}

impl Provenance {
    /// One line for Markdown reports.
    pub fn line(&self) -> String {
        format!(
            "commit {}, {}{} ({} cores; {}{}), {} build, renderer {}, {}",
            self.commit,
            self.cpu,
            if self.cpu_id.is_empty() { String::new() } else { format!(", {}", self.cpu_id) },
            self.cores,
            self.simd.join(" "),
            if self.caches.is_empty() { String::new() } else { format!("; {}", self.caches) },
            self.profile,
            self.adapter,
            self.crates.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cpu_id_and_caches_are_read_and_tell_two_cpus_of_one_name_apart() {
        let info = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\nstepping\t: 1\n\nprocessor\t: 1\ncpu family\t: 26\n";
        assert_eq!(cpu_id(info), "family 26 model 2 stepping 1");
        assert_eq!(cpu_id("model name : AMD EPYC\n"), "");
        assert_eq!(machine_from(info).cpu, "AMD EPYC");
        assert_eq!(machine_from("").cpu, "unknown");
        let scratch = crate::testing::scratch();
        let dir = scratch.path().join(format!("a2a_caches_{}", std::process::id()));
        for (i, level, kind, size) in [(0, "1", "Data", "48K"), (1, "1", "Instruction", "32K"), (2, "2", "Unified", "1024K"), (3, "3", "Unified", "32768K")] {
            let d = dir.join(format!("index{i}"));
            std::fs::create_dir_all(&d).unwrap();
            for (f, v) in [("level", level), ("type", kind), ("size", size)] {
                std::fs::write(d.join(f), format!("{v}\n")).unwrap();
            }
        }
        assert_eq!(caches(&dir), "L1d 48K L2 1024K L3 32768K");
        assert_eq!(caches(&dir.join("missing")), "");
        std::fs::remove_dir_all(&dir).ok();
        // Two records of one model name and SIMD set: apart when their ids or caches are known
        // and differ; records that predate the fields compare by name as before.
        let a = Provenance { cpu: "AMD EPYC".into(), simd: vec!["avx2".into()], adapter: "llvmpipe".into(), cpu_id: "family 26 model 2 stepping 1".into(), caches: "L2 1024K".into(), ..Provenance::default() };
        let b = Provenance { cpu_id: "family 25 model 17 stepping 1".into(), ..a.clone() };
        let c = Provenance { caches: "L2 512K".into(), ..a.clone() };
        let old = Provenance { cpu_id: String::new(), caches: String::new(), ..a.clone() };
        assert!(a.same_platform(&a.clone()) && !a.same_platform(&b) && !a.same_platform(&c));
        assert!(a.same_platform(&old) && old.same_platform(&b));
        assert!(a.line().contains("family 26 model 2 stepping 1") && a.line().contains("L2 1024K"));
    }
    #[test]
    fn crate_versions_come_from_the_lock_file() {
        let v = super::crate_versions();
        assert_eq!(v.get("rapier3d").map(String::as_str), Some("0.36.1"));
        assert!(v.get("candle-core").is_some_and(|s| s.starts_with("0.11")));
        assert!(v.contains_key("wgpu") && v.contains_key("gemm"));
    }
}
