//! What a figure was measured on: the CPU's model name and the features pih's kernels use
//! (AVX2, AVX-512, AMX), and the commit and command it was made with ([`Provenance`]). Every benchmark prints it first, and `infer::Engine::auto()` logs it
//! with the engine it picked.
//!
//! ```
//! let cpu = cpu::CpuInfo::detect();
//! println!("CPU: {cpu}");
//! ```

/// The CPU, as benchmarks and `infer::Engine::auto()` report it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct CpuInfo {
    /// `model name` of `/proc/cpuinfo` (Linux), else `"unknown"`.
    pub model: String,
    /// Logical CPUs this process may run on.
    pub threads: usize,
    /// The relevant features the CPU reports, in `/proc/cpuinfo`'s spelling: `avx2`, `fma`,
    /// `avx512f`, `avx512bw`, `avx512_vnni`, `amx_tile`, `amx_bf16`, `amx_int8`.
    pub features: Vec<&'static str>,
}

impl CpuInfo {
    /// Reads the model name and asks CPUID for the features.
    pub fn detect() -> CpuInfo {
        let model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|text| {
                text.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_owned())
            })
            .unwrap_or_else(|| "unknown".to_owned());
        CpuInfo {
            model,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            features: features(),
        }
    }

    /// Whether the CPU reports `feature` (spelled as in [`CpuInfo::features`]).
    pub fn has(&self, feature: &str) -> bool {
        self.features.contains(&feature)
    }
}

impl std::fmt::Display for CpuInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let absent: Vec<&str> = ["avx2", "avx512f", "amx_tile"]
            .into_iter()
            .filter(|x| !self.has(x))
            .collect();
        write!(
            f,
            "{}, {} threads, features: {}",
            self.model,
            self.threads,
            if self.features.is_empty() {
                "none of avx2/avx512/amx".to_owned()
            } else {
                self.features.join(" ")
            }
        )?;
        if !absent.is_empty() {
            write!(f, " (no {})", absent.join(", no "))?;
        }
        Ok(())
    }
}

#[cfg(target_arch = "x86_64")]
fn features() -> Vec<&'static str> {
    let mut out = Vec::new();
    let mut push = |name: &'static str, present: bool| {
        if present {
            out.push(name);
        }
    };
    push("avx2", std::arch::is_x86_feature_detected!("avx2"));
    push("fma", std::arch::is_x86_feature_detected!("fma"));
    push("avx512f", std::arch::is_x86_feature_detected!("avx512f"));
    push("avx512bw", std::arch::is_x86_feature_detected!("avx512bw"));
    push(
        "avx512_vnni",
        std::arch::is_x86_feature_detected!("avx512vnni"),
    );
    // CPUID.(EAX=7, ECX=0): EDX bit 24 AMX-TILE, bit 22 AMX-BF16, bit 25 AMX-INT8.
    let edx = std::arch::x86_64::__cpuid_count(7, 0).edx;
    push("amx_tile", edx & (1 << 24) != 0);
    push("amx_bf16", edx & (1 << 22) != 0);
    push("amx_int8", edx & (1 << 25) != 0);
    out
}

#[cfg(not(target_arch = "x86_64"))]
fn features() -> Vec<&'static str> {
    Vec::new()
}

/// The commit, CPU and command a table was made with.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Provenance {
    /// `git rev-parse --short HEAD` (+ "-dirty"), or "unknown".
    pub commit: String,
    /// The CPU model and its relevant features.
    pub cpu: String,
    /// The command line.
    pub command: String,
}

impl Provenance {
    /// Reads the commit and CPU now.
    pub fn now(command: &str) -> Provenance {
        let git = |args: &[&str]| {
            std::process::Command::new("git")
                .args(args)
                .output()
                .ok()
                .filter(|o| o.status.success())
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        };
        let commit = match git(&["rev-parse", "--short", "HEAD"]) {
            Some(c) => {
                let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                    .is_some_and(|s| !s.is_empty());
                if dirty { format!("{c}-dirty") } else { c }
            }
            None => "unknown".into(),
        };
        Provenance {
            commit,
            cpu: cpu_description(),
            command: command.to_owned(),
        }
    }
}

/// `model name` of /proc/cpuinfo, its logical CPU count and whether it has AMX, AVX-512 and
/// AVX2 (what decides the speed of pih's kernels).
pub fn cpu_description() -> String {
    let Ok(info) = std::fs::read_to_string("/proc/cpuinfo") else {
        return format!("{} CPU", std::env::consts::ARCH);
    };
    let field = |key: &str| {
        info.lines()
            .find(|l| l.starts_with(key))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_owned())
    };
    let model = field("model name").unwrap_or_else(|| std::env::consts::ARCH.to_owned());
    let flags = field("flags").unwrap_or_default();
    let has = |f: &str| flags.split_whitespace().any(|x| x == f);
    let features: Vec<&str> = ["amx_tile", "avx512f", "avx2"]
        .into_iter()
        .filter(|f| has(f))
        .collect();
    let cpus = info.lines().filter(|l| l.starts_with("processor")).count();
    format!(
        "{model}, {cpus} logical CPUs, {}",
        if features.is_empty() {
            "no AMX/AVX-512/AVX2".to_owned()
        } else {
            features.join(" ")
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_this_cpu_consistently() {
        let cpu = CpuInfo::detect();
        assert!(!cpu.model.is_empty());
        assert!(cpu.threads >= 1);
        let text = cpu.to_string();
        assert!(text.starts_with(&cpu.model), "{text}");
        #[cfg(target_arch = "x86_64")]
        {
            assert_eq!(cpu.has("avx2"), std::arch::is_x86_feature_detected!("avx2"));
            assert_eq!(
                cpu.has("avx512f"),
                std::arch::is_x86_feature_detected!("avx512f")
            );
        }
        for absent in ["avx2", "avx512f", "amx_tile"] {
            if !cpu.has(absent) {
                assert!(text.contains(&format!("no {absent}")), "{text}");
            }
        }
    }
}
