//! Golden hashes of every catalogue sequence at [`Scale::Small`]: the first frames, the last
//! frame, and everything a sequence states about itself (size, rate, regions, truth, camera,
//! gain, tone curve, roll/zoom, JPEG quality, occlusion). Refactors of the catalogue and the
//! scene code must keep these bit for bit; change the table only on purpose, when a sequence
//! is meant to change (the failure message prints the new table).

#![cfg(test)]

use super::{build, names, Scale, Sequence};
use crate::track::FramePixels;

/// FNV-1a, 64 bit: stable across Rust versions, unlike `DefaultHasher`.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn f64(&mut self, v: f64) {
        self.bytes(&v.to_bits().to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
}

fn hash_frame(h: &mut Fnv, s: &Sequence, k: usize) {
    let f = s.frame(k);
    h.u64(f.width() as u64);
    h.u64(f.height() as u64);
    match f.pixels() {
        FramePixels::U8(p) => h.bytes(p),
        FramePixels::U16(p) => p.iter().for_each(|v| h.bytes(&v.to_le_bytes())),
    }
}

/// (frames hash, description hash) of one sequence.
fn hashes(s: &Sequence) -> (u64, u64) {
    let mut frames = Fnv::new();
    let n = s.len();
    for k in (0..n.min(3)).chain(std::iter::once(n - 1)) {
        hash_frame(&mut frames, s, k);
    }
    let mut meta = Fnv::new();
    meta.bytes(s.name().as_bytes());
    meta.bytes(s.description().as_bytes());
    meta.u64(n as u64);
    meta.u64(s.width() as u64);
    meta.u64(s.height() as u64);
    meta.f64(s.fps());
    meta.f64(s.noise_sigma() as f64);
    meta.bytes(format!("{:?}", s.bit_depth()).as_bytes());
    for r in s.rois() {
        meta.bytes(r.to_string().as_bytes());
    }
    meta.bytes(format!("{:?}", s.reference_roi()).as_bytes());
    meta.bytes(format!("{:?}", s.shadow()).as_bytes());
    for k in 0..n {
        meta.f64(s.time_s(k));
        let c = s.camera_px(k);
        meta.f64(c.0);
        meta.f64(c.1);
        meta.f64(s.gain(k));
        meta.f64(s.gamma(k));
        let rz = s.roll_zoom(k);
        meta.f64(rz.0);
        meta.f64(rz.1);
        meta.u64(s.jpeg_quality(k) as u64);
        for t in 0..s.rois().len() {
            let d = s.truth(k, t);
            meta.f64(d.0);
            meta.f64(d.1);
            meta.u64(s.occluded(k, t) as u64);
            meta.f64(s.covered_fraction(k, t));
        }
    }
    (frames.0, meta.0)
}

/// (name, frames hash, description hash), computed on the catalogue before it was rewritten
/// in the scene vocabulary.
const GOLDEN: &[(&str, u64, u64)] = &[
    ("patch-0.5", 0xf690af629e3c8a33, 0x212a0c6e3dac8365),
    ("patch-20", 0xfa95bfb06aca4c48, 0xc462450be2e6ad8a),
    ("mts-sine", 0x49e87d02139f21aa, 0x718423b8a1ba9805),
    ("mts-sine-noise", 0x2819ae1e6732234a, 0xb414271f4d6b2417),
    ("free-fall", 0xb7f134a9e62fdb22, 0x970acef46ce8d05d),
    ("sine-brightness", 0x4497364e5a9847ba, 0x1099864a49569a80),
    ("bricks-sine", 0x3d1158cf5a44313d, 0xf02628d81eaf8e99),
    ("photo-sine", 0xd19621fec15bd960, 0x81986e14d3ea8650),
    ("shake", 0x9d666d701a4c606f, 0xca5336c9d3d2cebf),
    ("occlusion", 0xc9b874358ca62bd2, 0xcab4113f3f4c20c9),
    ("fast-jumps", 0x88d81d3d2b8b19d5, 0x3089fce0ece55b28),
    ("brick-photo-sine", 0xd0fbea1bee26fe18, 0x346e9956c6aa2a12),
    ("patch-0.5-u16", 0x87529e4d211e737d, 0x2a2f88b9b3069ede),
    ("shadow-sweep", 0x6d4bc1dfba790dc3, 0xe8e99d83c3253a3b),
    ("exposure-steps", 0xd66d5386c586ecfb, 0x83a10dc7cac89cfc),
    ("grating-fast", 0xc0ca5ef20eb2ce6c, 0xba3481b7807b9c5b),
    ("blur-fast", 0x4067d4c4f52a81da, 0x8979058d389ffba1),
    ("partial-occlusion", 0x6b748eff8eacbc02, 0x42b6101094032f38),
    ("shake-rotate", 0x1c5853d97dc4e608, 0x58cbcbe6dd27fbcf),
    ("jpeg-noise", 0x14908da488acf6bc, 0x18d85915c03a0054),
    ("dusk", 0x7ff737b113657417, 0x99c14b9ef06bae51),
    ("roll-zoom", 0x7e1cdf1a62e507f5, 0xdf6e057626bbd053),
    ("target-rotate", 0x690846d444abc09b, 0x1d6bcd55c87099fb),
    ("h264", 0x492ba964cbeceec5, 0xf5712739f20e17e2),
    ("low-light", 0x987beea17ef9862a, 0x9f25991c5c836d16),
    ("roll-far", 0x2ce64b8a72675432, 0x15369d31469ec3e0),
    ("roll-corner", 0x0fd608b47832b166, 0x8c9477e46b8bbb1e),
    ("modal-free-decay", 0x2c30922bf06cb9e1, 0x0f839f826837091d),
    ("modal-random", 0x26a2a1034d920aff, 0xd6d2e0b34310c48a),
    ("h264-crf28", 0xab0fd842e8461f63, 0x5ee0fbba3116b20e),
    ("dark-10", 0xe230f3d5a4bb8c53, 0xb0d2d74cb7d74367),
    ("noise-3", 0xcd947e3002fbb3a7, 0x396c5f9f9fa8fb3f),
    ("h264-drift", 0xc3f0dd66eb06c4b0, 0xb7bfcc9b3aeb360c),
    ("h264-ip", 0x75c31e34d6a3d49a, 0x91ef7765fb68ca30),
    ("dark-step", 0xb5593351d6c5fe82, 0xb10a0d51cb19e010),
    ("target-sweep", 0xca58851ad05fdb0a, 0x543225223df96403),
    ("h264-roll", 0x30f7c9a5c34f72a7, 0x0e7d03671f819bd2),
    ("rotate-photo", 0x522afdf76ecf83aa, 0xa291d7667304d393),
    ("rotate-dark", 0xc16d40f9c118da08, 0x37968e42ba9c3e57),
    ("rotate-roll", 0xad7592c69cad183a, 0x9a70bc1044b01264),
    ("marker-roll", 0xf61b7dd211a15176, 0x3ce8a914b47527d1),
    ("marker-pass", 0x71fb2ccf32245fc2, 0xd21660b6a3cfaaf8),
    ("marker-cover", 0x90f8457197b7578f, 0x4218b57fad2c6fd2),
];

#[test]
fn every_small_sequence_is_bit_for_bit_the_golden_one() {
    let now: Vec<(String, u64, u64)> = names()
        .iter()
        .map(|n| {
            let (f, m) = hashes(&build(n, Scale::Small).unwrap());
            (n.to_string(), f, m)
        })
        .collect();
    let table: String = now
        .iter()
        .map(|(n, f, m)| format!("    (\"{n}\", {f:#018x}, {m:#018x}),\n"))
        .collect();
    let golden: Vec<(String, u64, u64)> = GOLDEN
        .iter()
        .map(|(n, f, m)| (n.to_string(), *f, *m))
        .collect();
    assert_eq!(now, golden, "sequences changed; the table now is:\n{table}");
}
