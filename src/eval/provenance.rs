//! Where a table or a figure came from: the commit, the machine (CPU model and the SIMD
//! features the CPU offers, which candle's and gemm's kernels dispatch on at run time), the
//! render adapter and driver, and the versions of the crates that compute the numbers.
//! Training results differ between CPUs whose kernels take different SIMD paths (an AVX-512
//! Xeon against an AVX2 EPYC), so a record compares bit for bit only on the same CPU family.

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
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string()))
        .unwrap_or_else(|| "unknown".into());
    Machine {
        cpu,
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
    pub os: String,
    pub profile: String,
    /// The wgpu adapter and driver that rendered the frames (`none` where nothing rendered).
    pub adapter: String,
    /// Versions of the crates that compute the numbers, from `Cargo.lock`.
    pub crates: BTreeMap<String, String>,
}

impl Provenance {
    /// The same CPU model, SIMD set and render adapter: records should then match bit for bit.
    pub fn same_platform(&self, other: &Provenance) -> bool {
        self.cpu == other.cpu && self.simd == other.simd && self.adapter == other.adapter
    }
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
    let m = machine();
    Provenance {
        commit: commit(),
        cpu: m.cpu,
        cores: m.cores,
        simd: simd_features(),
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
            "commit {}, {} ({} cores; {}), {} build, renderer {}, {}",
            self.commit,
            self.cpu,
            self.cores,
            self.simd.join(" "),
            self.profile,
            self.adapter,
            self.crates.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn crate_versions_come_from_the_lock_file() {
        let v = super::crate_versions();
        assert_eq!(v.get("rapier3d").map(String::as_str), Some("0.36.1"));
        assert!(v.get("candle-core").is_some_and(|s| s.starts_with("0.11")));
        assert!(v.contains_key("wgpu") && v.contains_key("gemm"));
    }
}
