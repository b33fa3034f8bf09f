//! `render` and `demo`: the CPU reference rasteriser over a scene and a weather trajectory,
//! written as PNG frames, a GIF and (when ffmpeg is installed) an MP4.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;

use bevy_splat_weather::bake::BakedEffect;
use bevy_splat_weather::dynamics::BakedPlayback;
use bevy_splat_weather::effects::compose::FrameComposer;
use bevy_splat_weather::effects::trajectory::{TrajectoryHeader, TrajectoryReader};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::hash::hex;
use bevy_splat_weather::limits::{MemoryLimit, memory_limit};
use bevy_splat_weather::render::{GifWriter, RenderOptions, parse_image_size, plan_render, render, write_png};
use bevy_splat_weather::scene::camera::EyeOrbit;
use bevy_splat_weather::scene::camera::json::{NamedCamera, read_cameras, write_cameras};
use bevy_splat_weather::scene::camera::path::CameraPath;
use bevy_splat_weather::scene::{Camera, SimFrame};
use bevy_splat_weather::splat::GaussianCloud;

use crate::{LoadedScene, MeshChoice, ensure_parent, load_scene};

/// Arguments of `render`.
#[derive(Args, Debug, Clone)]
pub struct RenderArgs {
    /// Scene splat file (default: the embedded demo scene).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Weather trajectory (.wtraj from `simulate`) to draw over the scene.
    #[arg(long)]
    pub traj: Option<PathBuf>,
    /// The collision mesh the trajectory was simulated with (its bounds place the rain
    /// wetness grid): a file, `auto` or `none`. Default: `auto` (the cached extraction; the
    /// demo scene's own mesh) when the trajectory collided with a mesh, else `none`.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// INRIA cameras.json: the camera moves from the first to the `--path-end`-th camera
    /// (SLERP rotation, LERP centre), as the paper's render.py does.
    #[arg(long, conflicts_with = "orbit")]
    pub cameras: Option<PathBuf>,
    /// With --cameras: render every camera of the file as its own image, `<img_name>.png` at
    /// the camera's own resolution (to set beside the captured photos), at one trajectory
    /// frame — the first of --frames, else the last simulated — instead of the path.
    #[arg(long, requires = "cameras")]
    pub views: bool,
    /// Index of the last camera of the cameras.json path (the paper uses 0 → 10).
    #[arg(long, default_value_t = 10)]
    pub path_end: usize,
    /// Orbit inside the scene at eye height, or along its training cameras' ring when a
    /// cameras.json lies beside it (the default when no --cameras is given).
    #[arg(long)]
    pub orbit: bool,
    /// Degrees the orbit turns over the rendered frames.
    #[arg(long, default_value_t = 90.0)]
    pub orbit_degrees: f32,
    /// Frames to render, `a..b` (trajectory frame indices, b exclusive). Without a trajectory
    /// this is the number of orbit frames, `0..N`.
    #[arg(long)]
    pub frames: Option<String>,
    /// Render every N-th frame of the range.
    #[arg(long, default_value_t = 1)]
    pub every: u32,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "720x480")]
    pub size: String,
    /// The scene's up axis (+y, -y, +z, ...), as for `simulate`.
    #[arg(long)]
    pub up: Option<String>,
    /// Output folder for the PNG frames.
    #[arg(long, default_value = "out/render")]
    pub out: PathBuf,
    /// Also write an animated GIF.
    #[arg(long)]
    pub gif: Option<PathBuf>,
    /// Also write an MP4 (needs `ffmpeg` on PATH).
    #[arg(long)]
    pub mp4: Option<PathBuf>,
    /// Frames per second of the GIF / MP4.
    #[arg(long, default_value_t = 12)]
    pub fps: u32,
    /// Background colour as r,g,b in [0, 1].
    #[arg(long, default_value = "0,0,0")]
    pub background: String,
    /// Play a baked effect (.baked.ron from `bake`) over the trajectory: its networks refine
    /// the weather's motion and appearance from frame 0 on.
    #[arg(long, requires = "traj")]
    pub baked: Option<PathBuf>,
    /// Play the baked effect even on another scene than the one it was baked on.
    #[arg(long)]
    pub allow_other_scene: bool,
}

/// What a render run produced.
#[derive(Debug)]
pub struct RenderSummary {
    /// PNG frames written.
    pub frames: usize,
    /// Mean milliseconds per rendered frame (rasterisation only).
    pub mean_ms: f64,
    /// Largest number of Gaussians drawn in one frame.
    pub max_gaussians: usize,
}

/// Parse `WIDTHxHEIGHT`.
pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    Ok(parse_image_size(s)?)
}

/// Parse `a..b` (b exclusive).
fn parse_range(s: &str) -> Result<(u32, u32)> {
    let (a, b) = s.split_once("..").with_context(|| format!("--frames {s}: expected a..b, e.g. 0..100"))?;
    let a: u32 = a.trim().parse().with_context(|| format!("--frames {s}: start is not a number"))?;
    let b: u32 = b.trim().parse().with_context(|| format!("--frames {s}: end is not a number"))?;
    if b <= a {
        bail!("--frames {s}: the end must be greater than the start");
    }
    Ok((a, b))
}

fn parse_color(s: &str) -> Result<Vec3> {
    let v: Vec<f32> = s
        .split(',')
        .map(|c| c.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--background {s}: expected r,g,b"))?;
    if v.len() != 3 || v.iter().any(|c| !(0.0..=1.0).contains(c)) {
        bail!("--background {s}: expected three values in [0, 1]");
    }
    Ok(Vec3::new(v[0], v[1], v[2]))
}

/// The views of a scene for `render --orbit` and `demo` (see the `scene::camera::eye` notes):
/// with the scene's training cameras (`cameras.json`), a path through the first
/// `degrees / 360` of them in file order — the capture's ring; otherwise an orbit of
/// `degrees` inside the scene at eye height, looking at its middle.
pub fn scene_views(
    scene: &LoadedScene,
    frame: &SimFrame,
    count: usize,
    degrees: f32,
    width: u32,
    height: u32,
) -> Result<Vec<Camera>> {
    if let Some(path) = &scene.cameras {
        let cams = read_cameras(path)?;
        let n = cams.len();
        if n == 0 {
            bail!("{}: no cameras", path.display());
        }
        let used = ((n as f32 * (degrees.abs() / 360.0).min(1.0)).ceil() as usize).clamp(1, n);
        let keys: Vec<Camera> = cams[..used].iter().map(|c| c.camera.resized(width, height)).collect();
        return Ok(CameraPath::uniform(keys).context("camera ring")?.sample(count));
    }
    let points: Vec<Vec3> =
        (0..scene.cloud.len()).filter(|&i| scene.cloud.is_usable_at(i)).map(|i| scene.cloud.positions[i]).collect();
    let orbit = EyeOrbit::new(&points, frame, degrees).context("the scene has too few Gaussians for a view")?;
    Ok(orbit.cameras(count, degrees, width, height))
}

/// Where [`scene_views`] puts the camera, in words.
pub fn views_line(scene: &LoadedScene) -> String {
    match &scene.cameras {
        Some(path) => format!("the ring of the training cameras in {}", path.display()),
        None => "an orbit at eye height inside the scene, looking at its centre".to_string(),
    }
}

/// Cameras along the path from camera 0 to camera `end` of a cameras.json.
fn json_path_cameras(path: &Path, end: usize, count: usize, width: u32, height: u32) -> Result<Vec<Camera>> {
    let cams = read_cameras(path)?;
    let first = cams.first().with_context(|| format!("{}: no cameras", path.display()))?;
    let last = cams.get(end.min(cams.len() - 1)).unwrap_or(first);
    let keys = vec![first.camera.resized(width, height), last.camera.resized(width, height)];
    let path = CameraPath::new(keys, vec![0.0, 1.0]).context("camera path")?;
    Ok((0..count).map(|k| path.at(if count > 1 { k as f32 / (count - 1) as f32 } else { 0.0 })).collect())
}

/// `render`: load, compose each frame, rasterise, write.
pub fn run(args: &RenderArgs) -> Result<RenderSummary> {
    let (width, height) = parse_size(&args.size)?;
    let background = parse_color(&args.background)?;
    if args.every == 0 {
        bail!("--every 0: must be at least 1");
    }
    let header = args.traj.as_deref().map(|t| TrajectoryReader::open(t).map(|r| r.header().clone())).transpose()?;
    let default = header.as_ref().map_or(MeshChoice::Ground, MeshChoice::default_for);
    let scene =
        load_scene(args.scene.as_deref(), &MeshChoice::from_arg(args.mesh.as_deref(), default), args.up.as_deref())?;
    render_scene(args, &scene, width, height, background)
}

/// Render `scene` with the options of `args` (the scene is already loaded).
pub fn render_scene(
    args: &RenderArgs,
    scene: &LoadedScene,
    width: u32,
    height: u32,
    background: Vec3,
) -> Result<RenderSummary> {
    let started = Instant::now();
    let mut reader = args.traj.as_deref().map(TrajectoryReader::open).transpose()?;
    let frame = reader.as_ref().map_or(scene.prepared.frame, |r| r.header().frame);
    let (first, end) = match (&args.frames, &reader) {
        (Some(r), _) => parse_range(r)?,
        (None, Some(r)) => (0, r.header().frames_planned),
        (None, None) => (0, 1),
    };
    let selected: Vec<u32> = (first..end).step_by(args.every as usize).collect();
    let count = selected.len();
    let cameras = match &args.cameras {
        Some(path) => json_path_cameras(path, args.path_end, count, width, height)?,
        None => scene_views(scene, &frame, count, args.orbit_degrees, width, height)?,
    };
    let mut composer =
        reader.as_ref().map(|r| FrameComposer::from_header(r.header(), scene.wetness_bounds)).transpose().context(
            "the trajectory was simulated with a collision mesh: pass the same --mesh to render its wetness",
        )?;
    let mut playback = match (&args.baked, &reader, &composer) {
        (Some(path), Some(reader), Some(composer)) => {
            let baked = load_baked(path, reader.header(), &scene.cloud, args.allow_other_scene)?;
            Some(BakedPlayback::new(baked.dynamics, composer, reader.header().frame))
        }
        _ => None,
    };
    let options = RenderOptions { background, ..RenderOptions::default() };
    if let (true, Some(cameras_file)) = (args.views, &args.cameras) {
        // One trajectory frame: the first of --frames, else the last one simulated.
        let (target, to_end) = match &args.frames {
            Some(r) => (parse_range(r)?.0, false),
            None => (u32::MAX, true),
        };
        let mut next_record = 0u32;
        let cloud = compose_at(&mut reader, &mut composer, &mut playback, scene, &mut next_record, target, to_end)?;
        let shown = if reader.is_some() { next_record.saturating_sub(1) } else { 0 };
        return crate::render_views::render_views(cameras_file, &cloud, shown, &options, &args.out, started);
    }
    let mut sink = FrameSink::create(&args.out, args.gif.as_deref(), width, height, args.fps, options, count)?;
    let mut next_record = 0u32;
    for (k, &target_frame) in selected.iter().enumerate() {
        let cloud =
            compose_at(&mut reader, &mut composer, &mut playback, scene, &mut next_record, target_frame, false)?;
        sink.render_frame(&cloud, &cameras[k], target_frame)?;
    }
    let summary = sink.finish()?;
    if let Some(mp4) = &args.mp4 {
        write_mp4(&args.out, &selected, mp4, args.fps)?;
    }
    println!(
        "rendered {count} frames at {width}×{height} in {:.1} s ({:.0} ms/frame rasterisation, up to {} Gaussians) -> {}",
        started.elapsed().as_secs_f64(),
        summary.mean_ms,
        summary.max_gaussians,
        args.out.display()
    );
    if let Some(p) = &args.gif {
        println!("wrote {}", p.display());
    }
    Ok(summary)
}

/// The scene with the weather of trajectory frame `target` (reading on from `next_record`,
/// the next unread frame); `to_end`: stop quietly at the trajectory's last frame instead.
/// Without a trajectory, the scene alone.
fn compose_at(
    reader: &mut Option<TrajectoryReader<std::io::BufReader<std::fs::File>>>,
    composer: &mut Option<FrameComposer>,
    playback: &mut Option<BakedPlayback>,
    scene: &LoadedScene,
    next_record: &mut u32,
    target: u32,
    to_end: bool,
) -> Result<GaussianCloud> {
    let (Some(reader), Some(composer)) = (reader, composer) else { return Ok(scene.cloud.clone()) };
    while *next_record <= target {
        let Some(record) = reader.next_frame()? else {
            if to_end && *next_record > 0 {
                break;
            }
            bail!("trajectory ends before frame {target} (--frames beyond the simulated range)");
        };
        composer.push(&record);
        if let Some(p) = playback.as_mut() {
            p.advance(composer);
        }
        *next_record += 1;
    }
    Ok(match playback {
        Some(p) => composer.compose_with(&scene.cloud, &p.weather_gaussians(composer)),
        None => composer.compose(&scene.cloud),
    })
}

/// Loads a baked effect and checks it against the run it will play over: the trajectory must
/// simulate the same effect, and the scene must be the one the effect was baked on (unless
/// `allow_other_scene`). A different run of the same effect is expected (the networks
/// generalise over particles) and only noted.
pub fn load_baked(
    path: &Path,
    header: &TrajectoryHeader,
    scene: &GaussianCloud,
    allow_other_scene: bool,
) -> Result<BakedEffect> {
    let baked = BakedEffect::load(path)?;
    // The run's length may differ (a demo shows part of a run); everything else must match.
    let mut same_length = header.preset.clone();
    same_length.frames = baked.preset.frames;
    if baked.preset.to_ron_string() != same_length.to_ron_string() {
        bail!(
            "{}: baked for the effect `{}` with other settings than the trajectory's `{}`: simulate with the baked \
             preset (splat-weather effects {} --ron) or bake this trajectory",
            path.display(),
            baked.preset.name,
            header.preset.name,
            path.display()
        );
    }
    let hash = hex(scene.content_hash());
    if hash != baked.metadata.scene_hash {
        let message = format!(
            "{}: baked on another scene (content hash {}, {} Gaussians; this scene {hash}, {} Gaussians)",
            path.display(),
            baked.metadata.scene_hash,
            baked.metadata.scene_gaussians,
            scene.len()
        );
        if !allow_other_scene {
            bail!("{message}; pass --allow-other-scene to play it anyway");
        }
        eprintln!("warning: {message}");
    }
    println!(
        "baked:    {} ({} steps, guidance {}, Avg. Drift {})",
        path.display(),
        baked.metadata.steps,
        baked.metadata.guidance,
        baked.metadata.avg_drift.map_or_else(|| "n/a".into(), |d| format!("{d:.3e}"))
    );
    Ok(baked)
}

/// Rasterises frames and writes them as PNGs (and GIF frames), with a progress bar.
pub struct FrameSink {
    out: PathBuf,
    gif: Option<GifWriter>,
    width: u32,
    height: u32,
    options: RenderOptions,
    bar: indicatif::ProgressBar,
    frames: usize,
    raster_secs: f64,
    max_gaussians: usize,
    /// The camera of every frame written, for `cameras.json`.
    cameras: Vec<NamedCamera>,
    /// What a frame's render may plan to allocate (read once the scene is loaded).
    limit: MemoryLimit,
}

impl FrameSink {
    /// Create the output folder (and the GIF) for `count` frames.
    pub fn create(
        out: &Path,
        gif: Option<&Path>,
        width: u32,
        height: u32,
        fps: u32,
        options: RenderOptions,
        count: usize,
    ) -> Result<Self> {
        std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create directory", out.display()))?;
        let gif = match gif {
            Some(p) => {
                ensure_parent(p)?;
                Some(GifWriter::create(p, width, height, fps)?)
            }
            None => None,
        };
        let bar = indicatif::ProgressBar::new(count as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} frame {pos}/{len} {msg} ETA {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Ok(Self {
            out: out.to_path_buf(),
            gif,
            width,
            height,
            options,
            bar,
            frames: 0,
            raster_secs: 0.0,
            max_gaussians: 0,
            cameras: Vec::new(),
            limit: memory_limit(),
        })
    }

    /// The progress bar (to show simulation progress between rendered frames).
    pub fn bar(&self) -> &indicatif::ProgressBar {
        &self.bar
    }

    /// Render one frame and write `frame_<index>.png`.
    pub fn render_frame(&mut self, cloud: &GaussianCloud, camera: &Camera, index: u32) -> Result<()> {
        self.max_gaussians = self.max_gaussians.max(cloud.len());
        plan_render(cloud.len(), self.width, self.height, self.limit)?;
        let t = Instant::now();
        let camera = camera.resized(self.width, self.height);
        let image = render(cloud, &camera, &self.options);
        let secs = t.elapsed().as_secs_f64();
        self.raster_secs += secs;
        let rgba = image.to_rgba8();
        let name = format!("frame_{index:04}");
        write_png(&self.out.join(format!("{name}.png")), self.width, self.height, &rgba)?;
        self.cameras.push(NamedCamera::new(self.cameras.len() as u32, name, camera));
        if let Some(g) = self.gif.as_mut() {
            g.push_frame(&rgba)?;
        }
        self.frames += 1;
        self.bar.set_message(format!("{} Gaussians, {:.0} ms", cloud.len(), secs * 1e3));
        self.bar.inc(1);
        Ok(())
    }

    /// Close the GIF, write `cameras.json` (the camera of every frame, named after it) and
    /// report.
    pub fn finish(self) -> Result<RenderSummary> {
        self.bar.finish_and_clear();
        write_cameras(self.out.join("cameras.json"), &self.cameras)?;
        if let Some(g) = self.gif {
            g.finish()?;
        }
        let mean_ms = self.raster_secs * 1e3 / self.frames.max(1) as f64;
        Ok(RenderSummary { frames: self.frames, mean_ms, max_gaussians: self.max_gaussians })
    }
}

/// Encode the PNG frames with ffmpeg (H.264, yuv420p), or explain why not.
fn write_mp4(dir: &Path, frames: &[u32], out: &Path, fps: u32) -> Result<()> {
    let list = dir.join("frames.txt");
    let body: String = frames.iter().map(|f| format!("file 'frame_{f:04}.png'\n")).collect();
    std::fs::write(&list, body).with_context(|| format!("{}: cannot write", list.display()))?;
    ensure_parent(out)?;
    let tmp = out.with_extension("tmp.mp4");
    let status = std::process::Command::new("ffmpeg")
        .args(["-y", "-loglevel", "error", "-r", &fps.to_string(), "-f", "concat", "-safe", "0", "-i"])
        .arg(&list)
        .args(["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-c:v", "libx264"])
        .arg(&tmp)
        .status();
    let _ = std::fs::remove_file(&list);
    match status {
        Ok(s) if s.success() => {
            std::fs::rename(&tmp, out).with_context(|| format!("{}: cannot rename", out.display()))?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Ok(s) => {
            let _ = std::fs::remove_file(&tmp);
            bail!("--mp4 {}: ffmpeg failed ({s})", out.display())
        }
        Err(e) => bail!(
            "--mp4 {}: ffmpeg is not installed or not runnable ({e}); the PNG frames and GIF are written",
            out.display()
        ),
    }
}
