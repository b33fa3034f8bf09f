//! How much memory a job may plan to use, so that a scene, a simulation or an image too large
//! for the machine is refused up front — with the estimate and the limit — instead of being
//! killed by the OS halfway through.
//!
//! The limit is `SPLAT_WEATHER_MEMORY_LIMIT` when set (bytes, or with a `K`, `M`, `G` or `T`
//! suffix in powers of 1024: `512M`, `24G`), else 90 % of the memory the OS reports available
//! when the job starts (`MemAvailable` of `/proc/meminfo` on Linux), else [`FALLBACK_LIMIT`].
//! The estimates it is compared with are upper bounds measured by `tests/resource_bounds.rs`
//! (each stage states its bytes per item where it defines them).

use std::fmt;

/// Environment variable that sets the limit.
pub const MEMORY_LIMIT_ENV: &str = "SPLAT_WEATHER_MEMORY_LIMIT";
/// The limit where neither the variable nor the OS says: 8 GiB, a common laptop's memory.
pub const FALLBACK_LIMIT: u64 = 8 << 30;
/// Share of the available memory a job plans with (the rest is left to the OS and others).
const AVAILABLE_SHARE: f64 = 0.9;

/// Where the limit came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitSource {
    /// `SPLAT_WEATHER_MEMORY_LIMIT`.
    Environment,
    /// 90 % of the memory available when it was read.
    Available,
    /// [`FALLBACK_LIMIT`].
    Fallback,
}

/// A memory limit and its origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryLimit {
    /// Bytes.
    pub bytes: u64,
    /// Where it came from.
    pub source: LimitSource,
}

impl fmt::Display for MemoryLimit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let from = match self.source {
            LimitSource::Environment => "from SPLAT_WEATHER_MEMORY_LIMIT",
            LimitSource::Available => "90 % of the available memory; SPLAT_WEATHER_MEMORY_LIMIT sets another",
            LimitSource::Fallback => "the default; SPLAT_WEATHER_MEMORY_LIMIT sets another",
        };
        write!(f, "{} ({from})", human(self.bytes))
    }
}

/// `bytes` as people read them: `1.5 GiB`, `12.0 MiB`, `640 B`.
pub fn human(bytes: u64) -> String {
    const UNITS: [&str; 4] = ["KiB", "MiB", "GiB", "TiB"];
    if bytes < 1024 {
        return format!("{bytes} B");
    }
    let mut v = bytes as f64 / 1024.0;
    let mut unit = 0;
    while v >= 1024.0 && unit + 1 < UNITS.len() {
        v /= 1024.0;
        unit += 1;
    }
    format!("{v:.1} {}", UNITS[unit])
}

/// Parses `512`, `64K`, `512M`, `24G`, `1T` (powers of 1024; a trailing `B` or `iB` allowed).
pub fn parse_bytes(text: &str) -> Option<u64> {
    let t = text.trim();
    let t = t.strip_suffix("iB").or_else(|| t.strip_suffix('B')).unwrap_or(t);
    let (number, shift) = match t.chars().last()? {
        'K' | 'k' => (&t[..t.len() - 1], 10),
        'M' | 'm' => (&t[..t.len() - 1], 20),
        'G' | 'g' => (&t[..t.len() - 1], 30),
        'T' | 't' => (&t[..t.len() - 1], 40),
        _ => (t, 0),
    };
    let value: f64 = number.trim().parse().ok()?;
    let bytes = value * (1u64 << shift) as f64;
    (bytes.is_finite() && bytes >= 1.0 && bytes < u64::MAX as f64).then_some(bytes as u64)
}

/// `MemAvailable` of `/proc/meminfo`, bytes.
fn available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// The limit now (see the module notes). A variable that does not parse is ignored.
pub fn memory_limit() -> MemoryLimit {
    if let Some(bytes) = std::env::var(MEMORY_LIMIT_ENV).ok().as_deref().and_then(parse_bytes) {
        return MemoryLimit { bytes, source: LimitSource::Environment };
    }
    match available() {
        Some(a) => MemoryLimit { bytes: (a as f64 * AVAILABLE_SHARE) as u64, source: LimitSource::Available },
        None => MemoryLimit { bytes: FALLBACK_LIMIT, source: LimitSource::Fallback },
    }
}

/// A job that would need more memory than the limit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} needs about {} of memory, over the limit of {limit}", human(*.estimate))]
pub struct OverBudget {
    /// What was asked for, in words ("10,000,000 Gaussians of SH degree 3").
    pub what: String,
    /// Its estimated bytes.
    pub estimate: u64,
    /// The limit.
    pub limit: MemoryLimit,
}

/// `Ok` when `estimate` bytes fit in `limit`, else the refusal naming `what`.
pub fn check(what: impl FnOnce() -> String, estimate: u64, limit: MemoryLimit) -> Result<(), OverBudget> {
    if estimate <= limit.bytes { Ok(()) } else { Err(OverBudget { what: what(), estimate, limit }) }
}

/// `n` with thousands separators, for the messages (`10,000,000`).
pub fn grouped(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_suffixes() {
        assert_eq!(parse_bytes("512"), Some(512));
        assert_eq!(parse_bytes("64K"), Some(64 << 10));
        assert_eq!(parse_bytes(" 1.5G "), Some(3 << 29));
        assert_eq!(parse_bytes("24GiB"), Some(24 << 30));
        assert_eq!(parse_bytes("2t"), Some(2 << 40));
        assert_eq!(parse_bytes("100MB"), Some(100 << 20));
        for bad in ["", "G", "-1G", "0", "NaNM", "1e30T", "12X"] {
            assert_eq!(parse_bytes(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn refusals_name_what_the_estimate_and_the_limit() {
        let limit = MemoryLimit { bytes: 1 << 30, source: LimitSource::Environment };
        assert!(check(|| unreachable!(), 1 << 30, limit).is_ok());
        let e = check(|| "10,000,000 Gaussians".into(), 3 << 30, limit).expect_err("over");
        assert_eq!(
            e.to_string(),
            "10,000,000 Gaussians needs about 3.0 GiB of memory, over the limit of 1.0 GiB (from SPLAT_WEATHER_MEMORY_LIMIT)"
        );
        assert_eq!(
            (human(640), human(1536), grouped(10_000_000), grouped(999)),
            ("640 B".into(), "1.5 KiB".into(), "10,000,000".into(), "999".into())
        );
    }
}
