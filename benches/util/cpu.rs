//! CPU time for the benchmarks: on a shared machine, other processes take wall-clock time from a
//! run, not CPU time.

/// CPU seconds of all this process's threads (Linux; NaN elsewhere).
pub fn cpu_seconds() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else { return f64::NAN };
    let ns: f64 = tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .sum();
    ns / 1e9
}

/// The host's CPU in a line (model, family and model numbers, AVX-512, L2 and L3 sizes): lpnnd /
/// Embree ratios differ between hosts (Embree runs AVX-512 kernels where the CPU has them, and
/// the walk waits on memory), so the benches print it first. "unknown" without `/proc/cpuinfo`.
pub fn host() -> String {
    let Ok(info) = std::fs::read_to_string("/proc/cpuinfo") else { return "unknown".into() };
    let field = |key: &str| info.lines().filter_map(|l| l.split_once(':')).find(|(k, _)| k.trim() == key).map_or("?", |(_, v)| v.trim());
    let avx512 = field("flags").split_whitespace().any(|f| f == "avx512f");
    let cache = |index: u32| std::fs::read_to_string(format!("/sys/devices/system/cpu/cpu0/cache/index{index}/size")).map_or("?".into(), |s| s.trim().to_string());
    format!("{} (family {} model {}), AVX-512 {}, L2 {}, L3 {}", field("model name"), field("cpu family"), field("model"), if avx512 { "yes" } else { "no" }, cache(2), cache(3))
}
