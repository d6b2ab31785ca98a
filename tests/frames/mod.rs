//! Frames of the synthetic scene, and folders of them for the replay source.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::Path;

use dispwatch::capture::synthetic::SyntheticScene;
use dispwatch::config::{Config, SourceConfig};
use dispwatch::track::{Frame, Roi};

/// The first `n` frames of `cfg`'s synthetic source (its targets and reference region).
pub fn scene_frames(cfg: &Config, n: u64) -> Vec<Frame> {
    let SourceConfig::Synthetic(s) = &cfg.source else {
        panic!("scene_frames needs a synthetic source in the config");
    };
    let rois: Vec<Roi> = cfg.targets.iter().map(|t| t.roi()).collect();
    let mut scene = SyntheticScene::new(s, &rois, cfg.reference(), None);
    (0..n).map(|i| scene.render(i)).collect()
}

pub fn grey(f: &Frame) -> image::GrayImage {
    image::GrayImage::from_fn(f.width() as u32, f.height() as u32, |x, y| {
        image::Luma([f.get(x as usize, y as usize) as u8])
    })
}

/// Writes `frames` as `000.png`, `001.png`, ... through a temporary name, so a replay never
/// sees half a file.
pub fn write_frames(dir: &Path, frames: &[Frame]) {
    std::fs::create_dir_all(dir).unwrap();
    for (i, f) in frames.iter().enumerate() {
        let tmp = dir.join(format!("{i:03}.png.part"));
        grey(f)
            .save_with_format(&tmp, image::ImageFormat::Png)
            .unwrap();
        std::fs::rename(&tmp, dir.join(format!("{i:03}.png"))).unwrap();
    }
}
