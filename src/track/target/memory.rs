//! What a target holds in memory between frames (issue #19: 16 targets at 4K under 150 MiB).

use super::TargetTracker;

/// Heap bytes a target tracker holds, by part (allocated capacities).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TargetMemory {
    /// The current frame's region: raw, smoothed pyramid, interpolation coefficients.
    pub current_region: usize,
    /// What is kept of frame 0's reference region (its level-0 coefficients).
    pub reference_region: usize,
    /// The feature points' reference windows at every level (values and gradients).
    pub windows: usize,
    /// The search and cross-check templates, the reacquisition buffers and the score map.
    pub search: usize,
}

impl TargetMemory {
    /// All parts together.
    pub fn total(&self) -> usize {
        self.current_region + self.reference_region + self.windows + self.search
    }
}

impl TargetTracker {
    /// Heap bytes this target holds, by part (for the memory budget in docs/speed.md).
    pub fn memory(&self) -> TargetMemory {
        let f32s = |v: &Vec<f32>| 4 * v.capacity();
        let windows = self
            .points
            .iter()
            .flat_map(|p| p.levels.iter().flatten())
            .map(|t| f32s(&t.t) + f32s(&t.gx) + f32s(&t.gy) + f32s(&t.tmean) + f32s(&t.tnorm))
            .sum();
        TargetMemory {
            current_region: self.cur.heap_bytes(),
            reference_region: self.reference.heap_bytes(),
            windows,
            search: self.search_tmpl.heap_bytes()
                + self.xcheck_tmpl.heap_bytes()
                + self.xcheck_turned.heap_bytes()
                + self.search.heap_bytes()
                + 4 * self.map.scores.capacity()
                + self.template_sigma.as_ref().map_or(0, |t| t.heap_bytes()),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // Tests may panic on failure.
    use crate::track::testscene::Texture;
    use crate::track::{Roi, TargetTracker, TrackParams};

    /// A 128x128 target (the size of `benches/mem4k.toml`'s) after some frames of motion
    /// holds less than 1.6 MiB (it held about 4.6 MiB when the reference region kept its
    /// whole pyramid and every level was copied into a channel image).
    #[test]
    fn a_128_px_target_holds_under_1_6_mib() {
        let (w, h) = (640, 480);
        let tex = Texture::new(11, 60, 0.9);
        let frame = |dx: f64| tex.frame(w, h, dx, 0.5 * dx, 1.0, 1.0, dx.to_bits());
        let roi = Roi {
            x: 256,
            y: 176,
            w: 128,
            h: 128,
        };
        let mut t = TargetTracker::new(&frame(0.0), roi, &TrackParams::default()).unwrap();
        for k in 0..30 {
            // Erratic enough that the coarse levels are used too.
            let dx = if k % 3 == 0 { 6.0 } else { 0.3 * k as f64 };
            t.track(&frame(dx)).unwrap();
        }
        let m = t.memory();
        eprintln!("{m:?} total {:.2} MiB", m.total() as f64 / 1048576.0);
        assert!(m.total() < 1_677_722, "{m:?}");
        assert!(m.reference_region < m.current_region, "{m:?}");
    }
}
