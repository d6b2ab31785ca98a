//! `dispwatch analyze`: a recorded sequence in, a displacement time history out (CSV, PNG).

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, sync_channel, Receiver, Sender};

use crate::capture::{CaptureError, Coding, FolderFrames, VideoDecoder, VideoFrames};
use crate::track::{
    FeatureKind, Frame, FramePixels, Gradient, Interp, Method, Roi, Status, TrackError,
    TrackParams, Tracker, TrackerSample, Untextured, RETRY_SETUP_FRAMES,
};

/// Options of `dispwatch analyze`.
#[derive(Debug, Clone, clap::Args)]
pub struct AnalyzeArgs {
    /// A folder of frames (PNG, TIFF, JPEG, BMP, PGM; sorted by file name) or a video file.
    pub input: PathBuf,
    /// A target region X,Y,W,H in frame-0 pixels; repeat for several targets.
    #[arg(long = "roi", required = true, value_name = "X,Y,W,H")]
    pub rois: Vec<Roi>,
    /// A fixed region of the scene whose motion (camera shake, roll, zoom) is removed from
    /// every target; repeat for several (spread over the frame, they pin the roll and zoom
    /// down better).
    #[arg(long, value_name = "X,Y,W,H")]
    pub reference_roi: Vec<Roi>,
    /// Solver: lk, pyramid, warp, pyramid-warp, template, template-ssd.
    #[arg(long, default_value = "pyramid-warp")]
    pub method: Method,
    /// Gradient operator: central, sobel, scharr, central5, spline, sobel2 (default: scharr,
    /// or spline for the one-solve methods).
    #[arg(long)]
    pub gradient: Option<Gradient>,
    /// Interpolation: bilinear, bicubic, bspline.
    #[arg(long, default_value = "bspline")]
    pub interp: Interp,
    /// Feature points: harris, shi-tomasi, centroid, grid.
    #[arg(long, default_value = "shi-tomasi")]
    pub features: FeatureKind,
    /// Gaussian pre-smoothing sigma, px (default: 1.0, or 2.5 for the one-solve methods).
    #[arg(long, value_name = "PX")]
    pub sigma: Option<f32>,
    /// LK window side, px (default: 21, or 31 for the one-solve methods).
    #[arg(long, value_name = "PX")]
    pub window: Option<u32>,
    /// Pyramid levels above full resolution.
    #[arg(long, default_value_t = 3)]
    pub levels: u32,
    /// Maximum feature points per target.
    #[arg(long, default_value_t = 16, value_name = "N")]
    pub max_points: u32,
    /// Frame rate of the recording, frames/s (default: the video's, else 30).
    #[arg(long, value_name = "F")]
    pub fps: Option<f64>,
    /// Scale factor SF = Z/f = D/d (Eq. 3), mm per px, for the mm columns.
    #[arg(long, value_name = "S")]
    pub mm_per_px: Option<f64>,
    /// Forward-backward check: reject points whose backward track misses by more than this, px
    /// (0 = off).
    #[arg(long, value_name = "PX")]
    pub fb_max: Option<f32>,
    /// A sample is ok only when 3 sigma_px is within this, px (default 0.1; e.g. 0.5 for an
    /// H.264 video whose alarm thresholds are millimetres).
    #[arg(long, value_name = "PX")]
    pub ok_error_px: Option<f32>,
    /// A calibration written by `dispwatch calibrate --out` (scale, optional lens distortion);
    /// instead of --mm-per-px.
    #[arg(long, value_name = "FILE.toml", conflicts_with = "mm_per_px")]
    pub calibration: Option<PathBuf>,
    /// Do not re-acquire lost targets by template search (the solver alone).
    #[arg(long)]
    pub no_reacquire: bool,
    /// Write the CSV here instead of standard output.
    #[arg(long, value_name = "FILE.csv")]
    pub out: Option<PathBuf>,
    /// Write a PNG time history here.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Video decoder: auto (libav in this process when built with the `libav` feature, else
    /// the ffmpeg program), process (an ffmpeg child process), libav.
    #[arg(long, value_enum, default_value_t = DecoderArg::Auto)]
    pub decoder: DecoderArg,
    /// Vibration outputs (spectrum, modes).
    #[command(flatten)]
    pub vibration: super::analyze_spectrum::SpectrumArgs,
}

/// `--decoder`: which decoder reads a video file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum DecoderArg {
    #[default]
    Auto,
    Process,
    Libav,
}

impl From<DecoderArg> for VideoDecoder {
    fn from(d: DecoderArg) -> Self {
        match d {
            DecoderArg::Auto => VideoDecoder::Auto,
            DecoderArg::Process => VideoDecoder::Process,
            DecoderArg::Libav => VideoDecoder::Libav,
        }
    }
}

/// What can go wrong in `analyze`.
#[derive(Debug, thiserror::Error)]
pub enum AnalyzeError {
    #[error(transparent)]
    Input(#[from] CaptureError),
    #[error("--roi #{index} ({roi}): {source}")]
    Target {
        index: usize,
        roi: Roi,
        source: TrackError,
    },
    #[error("--reference-roi ({roi}): {source}")]
    Reference { roi: Roi, source: TrackError },
    #[error("frame {frame}: {source}")]
    Frame { frame: usize, source: TrackError },
    #[error("{what} = {value} is out of range: {expected}")]
    BadArg {
        what: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("cannot write {path}: {reason}")]
    Output { path: PathBuf, reason: String },
    #[error(transparent)]
    Calibration(#[from] crate::calib::CalibError),
    #[error("cannot start the frame reader thread: {reason}")]
    Thread { reason: String },
    #[error("vibration analysis{}: {reason}", target.map(|t| format!(" of target {t}")).unwrap_or_default())]
    Vibration {
        target: Option<usize>,
        reason: String,
    },
}

impl AnalyzeError {
    /// True when the user's input (files, regions, options) is at fault rather than the system.
    pub fn is_input_error(&self) -> bool {
        !matches!(
            self,
            AnalyzeError::Output { .. } | AnalyzeError::Thread { .. }
        )
    }
}

/// One CSV row: one frame, one target.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub frame: usize,
    pub time_s: f64,
    pub target: usize,
    pub sample: TrackerSample,
}

/// The header of the CSV `analyze` and `export` write.
/// The last eight columns: the sample's standard error (`sigma_px`, 1 sigma, radial), the
/// target's rotation (`rot_deg`), the camera's roll, zoom and shift of the frame (empty
/// without a reference region) and why the sample is not ok (`doubts`: names joined by `+`,
/// empty for an ok sample; [`crate::track::Doubts`]).
pub const CSV_HEADER: &str = "frame,time_s,target,dx_px,dy_px,dx_mm,dy_mm,status,zncc,inliers,points,residual,crosscheck_px,fb_px,reacquired,sigma_px,rot_deg,cam_roll_deg,cam_zoom,cam_dx_px,cam_dy_px,doubts";

/// Formats one row; `mm` is the displacement in millimetres (empty columns without a scale).
pub fn csv_line(row: &Row, mm: Option<(f64, f64)>) -> String {
    let s = &row.sample;
    let q = &s.raw.quality;
    let (mmx, mmy) = match mm {
        Some((x, y)) => (format!("{x:.6}"), format!("{y:.6}")),
        None => (String::new(), String::new()),
    };
    let f = |v: f32, d: usize| {
        if v.is_finite() {
            format!("{v:.d$}")
        } else {
            String::new()
        }
    };
    let g = |v: f64, d: usize| {
        if v.is_finite() {
            format!("{v:.d$}")
        } else {
            String::new()
        }
    };
    let cam = match &s.camera {
        Some(c) => format!(
            "{:.5},{:.6},{:.4},{:.4}",
            c.roll_deg, c.zoom, c.shift_px.0, c.shift_px.1
        ),
        None => String::from(",,,"),
    };
    format!(
        "{},{:.6},{},{:.6},{:.6},{},{},{},{},{},{},{},{},{},{},{},{},{cam},{}",
        row.frame,
        row.time_s,
        row.target,
        s.dx_px,
        s.dy_px,
        mmx,
        mmy,
        s.status,
        f(q.zncc, 4),
        q.inliers,
        q.points,
        f(q.residual, 3),
        f(q.crosscheck_px, 4),
        f(q.fb_error_px, 4),
        q.reacquired as u8,
        g(s.sigma_px, 5),
        g(s.rot_deg, 4),
        s.doubts,
    )
}

/// One target's count of samples by status and of the doubts behind those not ok: the
/// summary `analyze` prints on standard error at the end of a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tally {
    pub ok: usize,
    pub suspect: usize,
    pub lost: usize,
    /// Samples with each doubt, in [`crate::track::Doubts::ALL`]'s order.
    pub doubts: [usize; crate::track::Doubts::ALL.len()],
}

impl Tally {
    pub fn add(&mut self, s: &TrackerSample) {
        match s.status {
            Status::Ok => self.ok += 1,
            Status::Suspect => self.suspect += 1,
            Status::Lost => self.lost += 1,
        }
        for (n, (d, _)) in self.doubts.iter_mut().zip(crate::track::Doubts::ALL) {
            *n += s.doubts.contains(d) as usize;
        }
    }

    /// `target 0: 97.2 % ok (812 of 835), 22 suspect, 1 lost; why: imprecise 20, not_seen 1`
    /// (the doubts most frequent first).
    pub fn line(&self, target: usize) -> String {
        let n = self.ok + self.suspect + self.lost;
        let share = if n > 0 {
            100.0 * self.ok as f64 / n as f64
        } else {
            0.0
        };
        let mut out = format!(
            "target {target}: {share:.1} % ok ({} of {n}), {} suspect, {} lost",
            self.ok, self.suspect, self.lost
        );
        let mut why: Vec<(usize, &str)> = self
            .doubts
            .iter()
            .zip(crate::track::Doubts::ALL)
            .filter(|(k, _)| **k > 0)
            .map(|(k, (_, name))| (*k, name))
            .collect();
        // Most frequent first; ties in the listed order (the sort is stable).
        why.sort_by_key(|w| std::cmp::Reverse(w.0));
        if !why.is_empty() {
            let list: Vec<String> = why.iter().map(|(k, name)| format!("{name} {k}")).collect();
            out.push_str("; why: ");
            out.push_str(&list.join(", "));
        }
        out
    }
}

/// The tracker parameters the options ask for.
pub fn params_from(args: &AnalyzeArgs) -> Result<TrackParams, AnalyzeError> {
    let base = TrackParams::for_method(args.method);
    let p = TrackParams {
        gradient: args.gradient.unwrap_or(base.gradient),
        interp: args.interp,
        features: args.features,
        smooth_sigma_px: args.sigma.unwrap_or(base.smooth_sigma_px),
        window_px: args.window.unwrap_or(base.window_px),
        max_levels: args.levels,
        max_points: args.max_points,
        reacquire: !args.no_reacquire,
        fb_max_px: args.fb_max.unwrap_or(base.fb_max_px),
        ok_error_px: args.ok_error_px.unwrap_or(base.ok_error_px),
        ..base
    };
    p.validate().map_err(|e| match e {
        TrackError::BadParam {
            name,
            value,
            expected,
        } => AnalyzeError::BadArg {
            what: name,
            value,
            expected,
        },
        other => AnalyzeError::Frame {
            frame: 0,
            source: other,
        },
    })?;
    Ok(p)
}

/// Tracks every frame of `frames` and hands each row to `sink` as soon as it is known; each
/// frame goes to `recycle` once tracked (a reader reuses its buffer). Returns the number of
/// frames read.
pub fn analyze_frames<I, F, R>(
    frames: I,
    rois: &[Roi],
    references: &[Roi],
    params: &TrackParams,
    fps: f64,
    mut sink: F,
    mut recycle: R,
) -> Result<usize, AnalyzeError>
where
    I: Iterator<Item = Result<Frame, CaptureError>>,
    F: FnMut(&Row) -> Result<(), AnalyzeError>,
    R: FnMut(Frame),
{
    let mut frames = frames;
    let Some(first) = frames.next() else {
        return Ok(0);
    };
    let first = first?;
    for (index, roi) in rois.iter().enumerate() {
        if !roi.fits(first.width(), first.height()) {
            return Err(AnalyzeError::Target {
                index,
                roi: *roi,
                source: TrackError::RoiOutside {
                    roi: *roi,
                    width: first.width(),
                    height: first.height(),
                },
            });
        }
    }
    let mut tracker = build_tracker(&first, rois, references, params)?;
    recycle(first);
    for (i, roi, e) in tracker.unset_targets() {
        eprintln!(
            "dispwatch analyze: --roi #{i} ({roi}): {e}; its samples are lost, and it is tried \
             again every {RETRY_SETUP_FRAMES} frames (its displacement then counts from the \
             frame it is set up on)"
        );
    }
    let mut unset: Vec<bool> = (0..rois.len())
        .map(|i| tracker.target(i).is_none())
        .collect();
    for (target, _) in rois.iter().enumerate() {
        let points = tracker
            .target(target)
            .map_or(0, |t| t.points().len() as u32);
        if unset[target] {
            sink(&Row {
                frame: 0,
                time_s: 0.0,
                target,
                sample: TrackerSample::set_aside(target, None),
            })?;
            continue;
        }
        sink(&Row {
            frame: 0,
            time_s: 0.0,
            target,
            sample: TrackerSample {
                target,
                dx_px: 0.0,
                dy_px: 0.0,
                status: Status::Ok,
                doubts: crate::track::Doubts::NONE,
                sigma_px: 0.0,
                rot_deg: 0.0,
                camera: None,
                raw: crate::track::Measurement {
                    dx_px: 0.0,
                    dy_px: 0.0,
                    status: Status::Ok,
                    quality: crate::track::Quality {
                        zncc: 1.0,
                        inliers: points,
                        points,
                        fb_error_px: f32::NAN,
                        crosscheck_px: f32::NAN,
                        ..Default::default()
                    },
                },
            },
        })?;
    }
    let mut out = Vec::with_capacity(rois.len());
    let mut n = 1usize;
    for frame in frames {
        let frame = frame?;
        tracker
            .track_into(&frame, &mut out)
            .map_err(|source| AnalyzeError::Frame { frame: n, source })?;
        recycle(frame);
        for (i, was) in unset.iter_mut().enumerate() {
            if *was && tracker.target(i).is_some() {
                *was = false;
                eprintln!(
                    "dispwatch analyze: --roi #{i} ({}): set up on frame {n}; its displacement \
                     counts from that frame",
                    rois[i]
                );
            }
        }
        for s in &out {
            sink(&Row {
                frame: n,
                time_s: n as f64 / fps,
                target: s.target,
                sample: s.clone(),
            })?;
        }
        n += 1;
    }
    Ok(n)
}

fn build_tracker(
    first: &Frame,
    rois: &[Roi],
    references: &[Roi],
    params: &TrackParams,
) -> Result<Tracker, AnalyzeError> {
    // One build; only when it fails is each region built alone, to name the one at fault
    // (building every region twice would double the setup time). A target region with too
    // little texture is set aside (its samples lost, tried again later) while another can
    // be tracked; when none can, the run fails on the first.
    let err = match Tracker::set_up_on(first, rois, references, params, Untextured::Lost) {
        Ok(t) => {
            if t.set_up_targets().next().is_none() {
                if let Some((index, roi, source)) = t.unset_targets().next() {
                    return Err(AnalyzeError::Target {
                        index,
                        roi,
                        source: source.clone(),
                    });
                }
            }
            return Ok(t);
        }
        Err(e) => e,
    };
    for (index, roi) in rois.iter().enumerate() {
        crate::track::TargetTracker::new(first, *roi, params).map_err(|source| {
            AnalyzeError::Target {
                index,
                roi: *roi,
                source,
            }
        })?;
    }
    for &roi in references {
        crate::track::TargetTracker::new(first, roi, params)
            .map_err(|source| AnalyzeError::Reference { roi, source })?;
    }
    Err(AnalyzeError::Frame {
        frame: 0,
        source: err,
    })
}

/// An opened input: frames with their count and recorded rate when known.
pub struct Input {
    pub frames: ReadAhead,
    /// Hands the buffers of tracked frames back to the reader.
    pub recycler: Recycler,
    pub len: Option<usize>,
    pub fps: Option<f64>,
    /// How the frames were coded (a folder's raw or JPEG files, a video's codec).
    pub coding: Coding,
    /// What said so: `frame files`, or the codec ffmpeg named (`h264`), or `not found`.
    pub coding_from: String,
}

/// Frames decoded ahead of the tracker: two waiting hide the jitter of either side, and the
/// buffers in use stay few (these, one being read, one being tracked).
pub const READ_AHEAD_FRAMES: usize = 2;

/// A reader that fills the buffers it is given.
enum Reader {
    Folder(FolderFrames),
    Video(VideoFrames),
}

impl Reader {
    fn next_into(&mut self, buf: Vec<u8>) -> Option<Result<Frame, CaptureError>> {
        match self {
            Reader::Folder(f) => f.next_into(buf),
            Reader::Video(v) => v.next_into(buf),
        }
    }
}

/// Frames read (and decoded) on their own thread while the tracker works on the previous
/// ones, at most [`READ_AHEAD_FRAMES`] ahead. The reader stops at the first error, which is
/// the last item; dropping this stops it.
pub struct ReadAhead {
    frames: Receiver<Result<Frame, CaptureError>>,
}

impl Iterator for ReadAhead {
    type Item = Result<Frame, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.frames.recv().ok()
    }
}

/// Gives tracked frames' buffers back to a [`ReadAhead`], so reading allocates nothing per
/// frame once as many buffers as it keeps in flight exist.
#[derive(Clone)]
pub struct Recycler {
    spare: Sender<Vec<u8>>,
}

impl Recycler {
    pub fn give(&self, frame: Frame) {
        if let FramePixels::U8(buf) = frame.into_pixels() {
            // The reader may have ended: the buffer is then simply freed.
            let _ = self.spare.send(buf);
        }
    }
}

fn read_ahead(mut reader: Reader) -> Result<(ReadAhead, Recycler), AnalyzeError> {
    let (tx, frames) = sync_channel(READ_AHEAD_FRAMES);
    let (spare, spares) = channel::<Vec<u8>>();
    std::thread::Builder::new()
        .name("dispwatch-read".into())
        .spawn(move || loop {
            let buf = spares.try_recv().unwrap_or_default();
            let Some(read) = reader.next_into(buf) else {
                break;
            };
            let failed = read.is_err();
            if tx.send(read).is_err() || failed {
                break;
            }
        })
        .map_err(|e| AnalyzeError::Thread {
            reason: e.to_string(),
        })?;
    Ok((ReadAhead { frames }, Recycler { spare }))
}

/// Opens a folder of frames or a video file (with [`VideoDecoder::Auto`]).
pub fn open_input(path: &Path) -> Result<Input, AnalyzeError> {
    open_input_with(path, VideoDecoder::Auto)
}

/// Opens a folder of frames or a video file, the video with `decoder`.
pub fn open_input_with(path: &Path, decoder: VideoDecoder) -> Result<Input, AnalyzeError> {
    if !path.exists() {
        return Err(CaptureError::Missing {
            path: path.to_path_buf(),
        }
        .into());
    }
    let (reader, len, fps, coding, coding_from) = if path.is_dir() {
        let f = FolderFrames::open(path)?;
        let len = f.len();
        let coding = crate::capture::source::folder_coding(path);
        (
            Reader::Folder(f),
            Some(len),
            None,
            coding,
            "frame files".into(),
        )
    } else {
        let v = VideoFrames::open_decoder(path, decoder)?;
        let fps = v.fps();
        let name = v.codec_name();
        let coding = name.as_deref().map_or(Coding::Unknown, Coding::of_codec);
        let from = name.unwrap_or_else(|| "not found".into());
        (Reader::Video(v), None, fps, coding, from)
    };
    let (frames, recycler) = read_ahead(reader)?;
    Ok(Input {
        frames,
        recycler,
        len,
        fps,
        coding,
        coding_from,
    })
}

/// Runs `analyze`: returns (frames, targets) on success.
pub fn run(args: &AnalyzeArgs) -> Result<(usize, usize), AnalyzeError> {
    let params = params_from(args)?;
    if let Some(s) = args.mm_per_px {
        if !(s.is_finite() && s > 0.0) {
            return Err(AnalyzeError::BadArg {
                what: "--mm-per-px",
                value: s.to_string(),
                expected: "a positive number of mm per px",
            });
        }
    }
    if let Some(f) = args.fps {
        if !(f.is_finite() && f > 0.0) {
            return Err(AnalyzeError::BadArg {
                what: "--fps",
                value: f.to_string(),
                expected: "a positive frame rate, frames/s",
            });
        }
    }
    let input = open_input_with(&args.input, args.decoder.into())?;
    // Inter-coded (or unknown) frames: sigma_px carries the motion vectors' rounding.
    let params = TrackParams {
        inter_coded: params.inter_coded || input.coding.may_be_inter(),
        ..params
    };
    if !args.quiet {
        eprintln!(
            "{}: frames coded {} ({}){}",
            args.input.display(),
            input.coding.name(),
            input.coding_from,
            if params.inter_coded {
                "; sigma_px includes the motion vectors' rounding of an inter-frame codec"
            } else {
                ""
            }
        );
    }
    let fps = args.fps.or(input.fps).unwrap_or(30.0);
    let calibration = match (&args.calibration, args.mm_per_px) {
        (Some(path), _) => Some(crate::calib::Calibration::load_toml(path)?),
        (None, Some(s)) => Some(crate::calib::Calibration::new(
            crate::calib::Scale::uniform(s)?,
        )),
        (None, None) => None,
    };
    // Each target's displacement is converted at its own place in the image (its region's
    // centre), which is what lens distortion needs.
    let centres: Vec<(f64, f64)> = args.rois.iter().map(|r| r.centre()).collect();
    let to_mm = |target: usize, dx: f64, dy: f64| -> Result<Option<(f64, f64)>, AnalyzeError> {
        match &calibration {
            Some(c) => Ok(Some(c.displacement_mm(centres[target], (dx, dy))?)),
            None => Ok(None),
        }
    };
    let scale = calibration.as_ref();

    let out_path = args.out.clone();
    let mut writer: Box<dyn Write> = match &out_path {
        Some(p) => Box::new(std::io::BufWriter::new(std::fs::File::create(p).map_err(
            |e| AnalyzeError::Output {
                path: p.clone(),
                reason: e.to_string(),
            },
        )?)),
        None => Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
    };
    let out_name = out_path
        .clone()
        .unwrap_or_else(|| PathBuf::from("<stdout>"));
    let werr = |e: std::io::Error| AnalyzeError::Output {
        path: out_name.clone(),
        reason: e.to_string(),
    };
    writeln!(writer, "{CSV_HEADER}").map_err(werr)?;

    let bar = if !args.quiet && std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(input.len.unwrap_or(0) as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} {pos}/{len} frames [{elapsed_precise}] {per_sec} {wide_bar}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Some(b)
    } else {
        None
    };
    let ntargets = args.rois.len();
    let mut series: Vec<Vec<(f64, f64, f64)>> = vec![Vec::new(); ntargets];
    // Only ok samples feed the vibration analysis (suspect and lost ones are holes).
    let want_modes = args.vibration.wanted();
    let vib_params = want_modes.then(|| args.vibration.params()).transpose()?;
    let mut observations: Vec<Vec<crate::vibration::Observation>> = vec![Vec::new(); ntargets];
    let mut tallies = vec![Tally::default(); ntargets];
    let recycler = input.recycler;
    let frames = analyze_frames(
        input.frames,
        &args.rois,
        &args.reference_roi,
        &params,
        fps,
        |row| {
            let s = &row.sample;
            let mm = to_mm(row.target, s.dx_px, s.dy_px)?;
            writeln!(writer, "{}", csv_line(row, mm)).map_err(werr)?;
            tallies[row.target].add(s);
            let (vx, vy) = if s.status == Status::Lost {
                (f64::NAN, f64::NAN)
            } else {
                mm.unwrap_or((s.dx_px, s.dy_px))
            };
            series[row.target].push((row.time_s, vx, vy));
            if want_modes {
                let (ox, oy) = mm.unwrap_or((s.dx_px, s.dy_px));
                observations[row.target].push(crate::vibration::Observation {
                    time_s: row.time_s,
                    dx: ox,
                    dy: oy,
                    usable: s.status == Status::Ok,
                });
            }
            if let (Some(b), true) = (&bar, row.target + 1 == ntargets) {
                b.inc(1);
            }
            Ok(())
        },
        |frame| recycler.give(frame),
    )?;
    writer.flush().map_err(werr)?;
    drop(writer);
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if !args.quiet {
        for (i, t) in tallies.iter().enumerate() {
            eprintln!("{}", t.line(i));
        }
    }
    if let Some(plot) = &args.plot {
        write_plot(plot, &args.input, &series, scale.is_some())?;
    }
    if vib_params.is_some() {
        let unit = if scale.is_some() { "mm" } else { "px" };
        super::analyze_spectrum::finish(&args.vibration, &args.input, &observations, fps, unit)?;
    }
    Ok((frames, ntargets))
}

fn write_plot(
    path: &Path,
    input: &Path,
    series: &[Vec<(f64, f64, f64)>],
    mm: bool,
) -> Result<(), AnalyzeError> {
    use crate::plot::{write_time_history_png, PlotSeries};
    let mut lines = Vec::new();
    for (i, s) in series.iter().enumerate() {
        lines.push(PlotSeries {
            label: format!("target {i} dx"),
            points: s.iter().map(|p| (p.0, p.1)).collect(),
        });
        lines.push(PlotSeries {
            label: format!("target {i} dy"),
            points: s.iter().map(|p| (p.0, p.2)).collect(),
        });
    }
    let title = format!("dispwatch: {}", input.display());
    write_time_history_png(path, &title, if mm { "mm" } else { "px" }, &lines).map_err(|e| {
        AnalyzeError::Output {
            path: path.to_path_buf(),
            reason: e.to_string(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Doubts;

    #[test]
    fn the_summary_counts_statuses_and_names_the_doubts_most_frequent_first() {
        let mut t = Tally::default();
        let mut s = TrackerSample::set_aside(0, None);
        t.add(&s);
        s.status = Status::Ok;
        s.doubts = Doubts::NONE;
        for _ in 0..5 {
            t.add(&s);
        }
        s.status = Status::Suspect;
        s.doubts = Doubts::IMPRECISE | Doubts::PERIOD;
        t.add(&s);
        s.doubts = Doubts::IMPRECISE;
        t.add(&s);
        assert_eq!((t.ok, t.suspect, t.lost), (5, 2, 1));
        assert_eq!(
            t.line(3),
            "target 3: 62.5 % ok (5 of 8), 2 suspect, 1 lost; why: imprecise 2, set_aside 1, period 1"
        );
        assert_eq!(
            Tally::default().line(0),
            "target 0: 0.0 % ok (0 of 0), 0 suspect, 0 lost"
        );
    }
}
