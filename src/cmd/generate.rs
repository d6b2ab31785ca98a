//! `dispwatch generate NAME DIR`: writes a test sequence with exactly known motion as a frame
//! folder, with `truth.csv` and the `analyze` command line that tracks it.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::synth::{self, BitDepth, Scale, Sequence, SynthError};
use crate::track::FramePixels;

/// Options of `dispwatch generate`.
#[derive(Debug, Clone, clap::Args)]
pub struct GenerateArgs {
    /// Sequence name (see `--list`).
    #[arg(required_unless_present = "list")]
    pub name: Option<String>,
    /// Output folder (created; must be empty or not exist).
    #[arg(required_unless_present = "list")]
    pub dir: Option<PathBuf>,
    /// Size: full (the benchmark's) or small (fast, for trying things out).
    #[arg(long, default_value = "full")]
    pub scale: Scale,
    /// List the sequences and exit.
    #[arg(long)]
    pub list: bool,
}

/// What can go wrong in `generate`.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error(transparent)]
    Synth(#[from] SynthError),
    #[error("output folder {path} is not empty (refusing to mix sequences)")]
    NotEmpty { path: PathBuf },
    #[error("cannot write {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("give a sequence name and an output folder, or --list")]
    Usage,
}

/// The `--roi`, `--reference-roi` and `--fps` options that track `seq` with `analyze`.
pub fn analyze_options(seq: &Sequence) -> String {
    let mut s = String::new();
    for r in seq.rois() {
        s.push_str(&format!(" --roi {r}"));
    }
    if let Some(r) = seq.reference_roi() {
        s.push_str(&format!(" --reference-roi {r}"));
    }
    s.push_str(&format!(" --fps {}", seq.fps()));
    s
}

/// Runs `generate`; returns the text to print.
pub fn run(args: &GenerateArgs) -> Result<String, GenerateError> {
    if args.list {
        let mut out = String::new();
        for name in synth::names() {
            let seq = synth::build(name, Scale::Small)?;
            out.push_str(&format!("{name:18} {}\n", seq.description()));
        }
        return Ok(out);
    }
    let (Some(name), Some(dir)) = (&args.name, &args.dir) else {
        return Err(GenerateError::Usage);
    };
    let seq = synth::build(name, args.scale)?;
    write_sequence(&seq, dir)?;
    Ok(format!(
        "wrote {} frames of '{}' ({}x{}, {} fps) and truth.csv to {}\ntrack it with:\n  dispwatch analyze {}{}\n",
        seq.len(),
        seq.name(),
        seq.width(),
        seq.height(),
        seq.fps(),
        dir.display(),
        dir.display(),
        analyze_options(&seq)
    ))
}

/// Writes every frame of `seq` as PNG (8- or 16-bit grey) into `dir`, plus `truth.csv`
/// (`frame,time_s,target,dx_px,dy_px,occluded`) and `sequence.txt`.
pub fn write_sequence(seq: &Sequence, dir: &Path) -> Result<(), GenerateError> {
    let werr = |path: &Path, e: &dyn std::fmt::Display| GenerateError::Write {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    if dir.exists() {
        let mut entries = std::fs::read_dir(dir).map_err(|e| werr(dir, &e))?;
        if entries.next().is_some() {
            return Err(GenerateError::NotEmpty {
                path: dir.to_path_buf(),
            });
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| werr(dir, &e))?;
    for k in 0..seq.len() {
        let f = seq.frame(k);
        let path = dir.join(format!("frame_{k:05}.png"));
        let (w, h) = (f.width() as u32, f.height() as u32);
        let res = match (f.pixels(), seq.bit_depth()) {
            (FramePixels::U8(d), _) => image::GrayImage::from_raw(w, h, d.clone())
                .map(|img| img.save(&path).map_err(|e| e.to_string())),
            (FramePixels::U16(d), BitDepth::U16 | BitDepth::U8) => {
                image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, d.clone())
                    .map(|img| img.save(&path).map_err(|e| e.to_string()))
            }
        };
        match res {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(werr(&path, &e)),
            None => return Err(werr(&path, &"frame buffer does not match its size")),
        }
    }
    let truth = dir.join("truth.csv");
    let mut t =
        std::io::BufWriter::new(std::fs::File::create(&truth).map_err(|e| werr(&truth, &e))?);
    let mut body = String::from("frame,time_s,target,dx_px,dy_px,occluded\n");
    for k in 0..seq.len() {
        for i in 0..seq.rois().len() {
            let (dx, dy) = seq.truth(k, i);
            body.push_str(&format!(
                "{k},{:.6},{i},{dx:.6},{dy:.6},{}\n",
                seq.time_s(k),
                seq.occluded(k, i) as u8
            ));
        }
    }
    t.write_all(body.as_bytes()).map_err(|e| werr(&truth, &e))?;
    t.flush().map_err(|e| werr(&truth, &e))?;
    let info = dir.join("sequence.txt");
    std::fs::write(
        &info,
        format!(
            "{}: {}\nanalyze options:{}\n",
            seq.name(),
            seq.description(),
            analyze_options(seq)
        ),
    )
    .map_err(|e| werr(&info, &e))?;
    Ok(())
}
