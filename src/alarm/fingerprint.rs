//! Fingerprints (stable per unit, target, rule and level) and idempotency keys (unique per
//! transition, across restarts).

use sha2::{Digest, Sha256};

use super::{Level, Phase};

/// Lower-case hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// First 16 hex digits (64 bits) of SHA-256 over `unit/target/rule/level`: the same rule
/// level of the same unit has the same fingerprint across restarts and versions.
pub fn fingerprint(unit: &str, target: &str, rule: &str, level: Level) -> String {
    let mut h = Sha256::new();
    for part in [unit, target, rule, level.name()] {
        // Length-prefixed so ("a/b", "c") and ("a", "b/c") differ.
        h.update((part.len() as u64).to_le_bytes());
        h.update(part.as_bytes());
    }
    hex(&h.finalize()[..8])
}

/// `<fingerprint>-<at_ms>-<phase>-<run>-<seq>`: `run` names this process run (different at
/// every start) and `seq` counts transitions within it, so keys never repeat, even for two
/// transitions of one rule in the same millisecond or after a restart.
pub fn idempotency_key(fingerprint: &str, at_ms: i64, phase: Phase, run: &str, seq: u64) -> String {
    format!("{fingerprint}-{at_ms}-{}-{run}-{seq}", phase.name())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fingerprints_are_stable_and_distinct() {
        let a = fingerprint("u", "span-1", "deflection", Level::Alarm);
        assert_eq!(a, fingerprint("u", "span-1", "deflection", Level::Alarm));
        assert_eq!(a.len(), 16);
        assert_ne!(a, fingerprint("u", "span-1", "deflection", Level::Warning));
        assert_ne!(a, fingerprint("u", "span-2", "deflection", Level::Alarm));
        assert_ne!(
            fingerprint("a/b", "c", "r", Level::Alarm),
            fingerprint("a", "b/c", "r", Level::Alarm)
        );
        // Pinned (python3: sha256 over u64-LE length + bytes of each part, first 8 bytes):
        // receivers store fingerprints, so the recipe must not change.
        assert_eq!(
            fingerprint("unit", "t", "r", Level::Warning),
            "0978d2700af18a7d"
        );
    }

    #[test]
    fn keys_differ_by_run_and_sequence() {
        let k1 = idempotency_key("f", 10, Phase::Firing, "r1", 0);
        assert_ne!(k1, idempotency_key("f", 10, Phase::Firing, "r2", 0));
        assert_ne!(k1, idempotency_key("f", 10, Phase::Firing, "r1", 1));
        assert_eq!(hex(&[0, 255, 16]), "00ff10");
    }
}
