//! GPU splatting through Bevy (`SplatRenderPlugin`), checked against the CPU reference
//! rasteriser `render::render` on the same camera: headless apps render into an `Rgba8Unorm`
//! image that is read back and compared by PSNR.
//!
//! The GPU path differs from the CPU in two documented ways only: it composites back to front
//! without the CPU's early stop at transmittance 10⁻⁴, and it evaluates each splat inside its
//! 3σ square where the CPU evaluates every pixel of the 16×16 tiles the square touches. Both
//! change a pixel by at most a few 8-bit steps, so the renders must agree to ≥ 40 dB PSNR.
//! (Measured on lavapipe: 54–56 dB on the demo scene and fox.ply; 43 dB on the dense SH-3
//! kacy scene, because lavapipe rounds towards zero when it blends into the HDR `Rgba16Float`
//! texture — a CPU emulation of round-towards-zero f16 blending gives the same 43.2 dB and the
//! same −1.5-level bias, round-to-nearest f16 gives 58 dB.)
//!
//! Needs a GPU adapter (Mesa lavapipe is enough). Without one the tests skip with a message,
//! and fail under `CI=true`.
#![cfg(feature = "plugin")]

mod common;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, Mutex, MutexGuard};

use bevy::asset::RenderAssetUsages;
use bevy::camera::{Hdr, RenderTarget};
use bevy::core_pipeline::tonemapping::{DebandDither, Tonemapping};
use bevy::prelude::*;
use bevy::render::RenderApp;
use bevy::render::gpu_readback::{Readback, ReadbackComplete};
use bevy::render::render_resource::{Extent3d, TextureDimension, TextureFormat, TextureUsages};
use bevy::render::renderer::{RenderDevice, RenderQueue};
use bevy::render::view::Msaa;
use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::plugin::{
    DynamicSplats, GpuRadixSort, SortMode, SplatAssetPlugin, SplatCloud, SplatCloudInstance, SplatRenderPlugin,
    SplatRenderSettings, bevy_camera_for, camera_from_bevy,
};
use bevy_splat_weather::plugin::{
    WeatherBackend, WeatherEffect, WeatherPlugin, WeatherPreset, WeatherPresetPlugin, WeatherStats,
};
use bevy_splat_weather::render::{RenderOptions, render};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::Camera as PinholeCamera;
use bevy_splat_weather::splat::{self, GaussianCloud, LoadOptions, SplatFormat, rgb_to_sh_dc};

/// Small images keep lavapipe and the CPU reference fast.
const WIDTH: u32 = 128;
const HEIGHT: u32 = 96;
/// Agreement required between GPU and CPU renders.
const MIN_PSNR_DB: f64 = 40.0;
/// Frames after a change whose readbacks may still show the old state (the copy is mapped at
/// the end of one frame and delivered during the next).
const STALE_FRAMES: usize = 3;
/// Most frames to wait for a render to settle.
const MAX_FRAMES: usize = 60;

/// One GPU app at a time: lavapipe shares two cores between all of them.
static GPU_LOCK: Mutex<()> = Mutex::new(());

/// A headless app rendering one camera into a read-back image.
struct Gpu {
    app: App,
    latest: Arc<Mutex<Option<Vec<u8>>>>,
    camera: Entity,
    _lock: MutexGuard<'static, ()>,
}

/// The headless app, or `None` (after saying why) when there is no GPU adapter.
fn gpu(hdr: bool) -> Option<Gpu> {
    gpu_with(hdr, Msaa::Off)
}

fn gpu_with(hdr: bool, msaa: Msaa) -> Option<Gpu> {
    let lock = GPU_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let built = catch_unwind(AssertUnwindSafe(|| {
        let mut app = App::new();
        app.add_plugins(bevy_splat_weather::plugin::headless_plugins()).add_plugins((
            SplatAssetPlugin,
            SplatRenderPlugin,
            WeatherPresetPlugin,
            WeatherPlugin::default(),
        ));
        app.finish();
        app.cleanup();
        app
    }));
    let mut app = match built {
        Ok(app) => app,
        Err(panic) => {
            let why = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                .unwrap_or_default();
            assert!(
                !common::in_ci(),
                "CI=true but no GPU adapter could be created ({why}); install mesa-vulkan-drivers"
            );
            eprintln!("skipping: no GPU adapter ({why})");
            return None;
        }
    };

    let mut target = Image::new_uninit(
        Extent3d { width: WIDTH, height: HEIGHT, depth_or_array_layers: 1 },
        TextureDimension::D2,
        TextureFormat::Rgba8Unorm,
        RenderAssetUsages::RENDER_WORLD,
    );
    target.texture_descriptor.usage |= TextureUsages::RENDER_ATTACHMENT | TextureUsages::COPY_SRC;
    let image = app.world_mut().resource_mut::<Assets<Image>>().add(target);
    let mut camera = app.world_mut().spawn((
        Camera3d::default(),
        Camera { clear_color: ClearColorConfig::Custom(Color::BLACK), ..default() },
        RenderTarget::Image(image.clone().into()),
        Tonemapping::None,
        DebandDither::Disabled,
        msaa,
    ));
    if hdr {
        camera.insert(Hdr);
    }
    let camera = camera.id();
    let latest = Arc::new(Mutex::new(None));
    let sink = latest.clone();
    app.world_mut().spawn(Readback::texture(image.clone())).observe(move |done: On<ReadbackComplete>| {
        *sink.lock().unwrap_or_else(|e| e.into_inner()) = Some(done.data.clone());
    });
    Some(Gpu { app, latest, camera, _lock: lock })
}

impl Gpu {
    /// Points the Bevy camera where `camera` looks (through `bevy_camera_for`) and returns the
    /// pinhole camera the Bevy camera is converted back to (`camera_from_bevy`).
    fn look(&mut self, camera: &PinholeCamera) -> PinholeCamera {
        let (transform, projection) = bevy_camera_for(camera);
        let back = camera_from_bevy(&GlobalTransform::from(transform), &projection, UVec2::new(WIDTH, HEIGHT));
        self.app.world_mut().entity_mut(self.camera).insert((transform, Projection::Perspective(projection)));
        back
    }

    fn sort(&mut self, sort: SortMode) {
        self.app.world_mut().resource_mut::<SplatRenderSettings>().sort = sort;
    }

    fn add_cloud(&mut self, cloud: GaussianCloud, transform: Transform) -> Entity {
        let handle = self
            .app
            .world_mut()
            .resource_mut::<Assets<SplatCloud>>()
            .add(SplatCloud { cloud, format: SplatFormat::InriaPly });
        self.app.world_mut().spawn((SplatCloudInstance(handle), transform)).id()
    }

    /// Runs frames until the read-back image is the same twice in a row (after discarding the
    /// frames that may still show the previous state); RGBA8, tightly packed rows.
    fn frame(&mut self) -> Vec<u8> {
        let mut previous: Option<Vec<u8>> = None;
        for n in 0..MAX_FRAMES {
            self.app.update();
            let Some(data) = self.latest.lock().unwrap_or_else(|e| e.into_inner()).take() else { continue };
            if n < STALE_FRAMES {
                continue;
            }
            let data = unpad_rows(data);
            if previous.as_ref() == Some(&data) {
                return data;
            }
            previous = Some(data);
        }
        panic!("the GPU image did not settle within {MAX_FRAMES} frames");
    }

    fn render_device(&self) -> (RenderDevice, RenderQueue) {
        let world = self.app.sub_app(RenderApp).world();
        (world.resource::<RenderDevice>().clone(), world.resource::<RenderQueue>().clone())
    }
}

/// Strips wgpu's 256-byte row alignment from a texture readback.
fn unpad_rows(data: Vec<u8>) -> Vec<u8> {
    let row = WIDTH as usize * 4;
    let padded = row.div_ceil(256) * 256;
    if data.len() == row * HEIGHT as usize {
        return data;
    }
    assert_eq!(data.len(), padded * HEIGHT as usize, "unexpected readback size");
    data.chunks(padded).flat_map(|r| r[..row].to_vec()).collect()
}

/// PSNR of the RGB channels, dB (∞ for identical images).
fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let (mut se, mut n) = (0.0f64, 0usize);
    for (pa, pb) in a.chunks(4).zip(b.chunks(4)) {
        for c in 0..3 {
            let d = f64::from(pa[c]) - f64::from(pb[c]);
            se += d * d;
            n += 1;
        }
    }
    let mse = se / n as f64;
    if mse == 0.0 { f64::INFINITY } else { 10.0 * (255.0f64 * 255.0 / mse).log10() }
}

/// Fraction of pixels with any channel above 8/255 (so a comparison is not of two black images).
fn coverage(rgba: &[u8]) -> f64 {
    rgba.chunks(4).filter(|p| p[..3].iter().any(|&c| c > 8)).count() as f64 / (rgba.len() / 4) as f64
}

fn cpu(cloud: &GaussianCloud, camera: &PinholeCamera) -> Vec<u8> {
    render(cloud, camera, &RenderOptions::default()).to_rgba8()
}

/// Renders `cloud` on the GPU and the CPU from each camera and checks they agree.
fn assert_parity(gpu: &mut Gpu, cloud: &GaussianCloud, cameras: &[PinholeCamera], what: &str) {
    for (k, camera) in cameras.iter().enumerate() {
        let pinhole = gpu.look(camera);
        let got = gpu.frame();
        let want = cpu(cloud, &pinhole);
        let db = psnr(&got, &want);
        eprintln!("{what}, view {k}: PSNR {db:.1} dB, coverage {:.2}", coverage(&want));
        assert!(coverage(&want) > 0.1, "{what}, view {k}: the CPU image is nearly empty; bad camera");
        assert!(db >= MIN_PSNR_DB, "{what}, view {k}: GPU vs CPU PSNR {db:.1} dB < {MIN_PSNR_DB} dB");
    }
}

fn orbit(target: Vec3, radius: f32, up: Vec3, angles: &[f32], lift: f32) -> Vec<PinholeCamera> {
    let side = if up.z.abs() > 0.5 { Vec3::X } else { Vec3::Z };
    let other = up.cross(side);
    angles
        .iter()
        .map(|&a| {
            let eye = target + radius * (side * a.cos() + other * a.sin()) + up * lift;
            PinholeCamera::look_at(eye, target, up, WIDTH, HEIGHT, 0.9)
        })
        .collect()
}

fn demo() -> (GaussianCloud, Vec<PinholeCamera>) {
    let scene = build_demo_scene(&DemoSceneOptions { target_gaussians: 20_000, ..DemoSceneOptions::default() });
    let cameras = orbit(scene.camera_target, scene.suggested_orbit_radius, Vec3::Y, &[0.3, 2.2, 4.4], 1.8);
    (scene.cloud, cameras)
}

#[test]
fn demo_scene_matches_the_cpu_reference_with_both_sorts() {
    let Some(mut gpu) = gpu(true) else { return };
    let (cloud, cameras) = demo();
    gpu.add_cloud(cloud.clone(), Transform::IDENTITY);
    for sort in [SortMode::Gpu, SortMode::Cpu] {
        gpu.sort(sort);
        assert_parity(&mut gpu, &cloud, &cameras, &format!("demo scene, {sort:?} sort"));
    }
}

#[test]
fn fox_matches_the_cpu_reference() {
    let Some(path) = common::testdata("splats/fox.ply") else { return };
    let fox = splat::read_splat_file(&path, LoadOptions::default()).expect("fox.ply loads").cloud;
    let Some(mut gpu) = gpu(true) else { return };
    gpu.add_cloud(fox.clone(), Transform::IDENTITY);
    // z-up, centred on the z axis about 1.25 high.
    let cameras = orbit(Vec3::new(0.0, 0.0, 1.2), 4.0, Vec3::Z, &[0.5, 3.0], 1.0);
    assert_parity(&mut gpu, &fox, &cameras, "fox.ply");
}

#[test]
fn sh_degree_3_file_matches_the_cpu_reference() {
    let Some(path) = common::testdata("splats/kacy_iter7000.ply") else { return };
    let kacy = splat::read_splat_file(&path, LoadOptions::default()).expect("kacy loads").cloud;
    assert_eq!(kacy.sh_degree, 3);
    let Some(mut gpu) = gpu(true) else { return };
    gpu.add_cloud(kacy.clone(), Transform::IDENTITY);
    // Frame the cloud by robust statistics: the per-axis median centre and median distance.
    let (centre, radius) = kacy.median_center_and_distance().expect("finite centres");
    let cameras = orbit(centre, 1.5 * radius, Vec3::NEG_Y, &[0.0, 2.5], 0.2 * radius);
    assert_parity(&mut gpu, &kacy, &cameras, "kacy_iter7000.ply (SH 3)");
}

/// `cloud`'s Gaussians `range` expressed in the local frame of `transform` (rigid + uniform
/// scale; SH degree 0, so colours need no rotation).
fn to_local(cloud: &GaussianCloud, range: std::ops::Range<usize>, transform: &Transform) -> GaussianCloud {
    let inverse = transform.compute_affine().inverse();
    let mut out = GaussianCloud::with_degree(cloud.sh_degree);
    for i in range {
        out.push(
            inverse.transform_point3(cloud.positions[i]),
            cloud.log_scales[i] - Vec3::splat(transform.scale.x.ln()),
            transform.rotation.inverse() * cloud.rotations[i],
            cloud.opacity_logits[i],
            cloud.sh_dc[i],
            cloud.rest(i),
        );
    }
    out
}

#[test]
fn a_scene_split_into_two_transformed_entities_renders_like_one_cloud() {
    let Some(mut gpu) = gpu(true) else { return };
    let (cloud, cameras) = demo();
    assert_eq!(cloud.sh_degree, 0);
    // Every other Gaussian in each half, so the halves interleave in depth everywhere.
    let mut even = cloud.clone();
    even.retain_indices(|i| i % 2 == 0);
    let mut odd = cloud.clone();
    odd.retain_indices(|i| i % 2 == 1);
    let transform = Transform {
        translation: Vec3::new(0.7, -0.2, 1.1),
        rotation: Quat::from_euler(EulerRot::YXZ, 0.8, -0.3, 0.2),
        scale: Vec3::splat(1.7),
    };
    let n = odd.len();
    gpu.add_cloud(even, Transform::IDENTITY);
    gpu.add_cloud(to_local(&odd, 0..n, &transform), transform);
    assert_parity(&mut gpu, &cloud, &cameras[..2], "demo scene in two entities");
}

/// A few large Gaussians in a row in front of a camera looking down −z from (0, 0, 6).
fn blobs(seed: u64, n: usize) -> GaussianCloud {
    let mut rng = SplitMix64::new(seed);
    let mut cloud = GaussianCloud::with_degree(0);
    for _ in 0..n {
        let p = Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()) * 0.6;
        let colour = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
        let q = Quat::from_xyzw(rng.normal_f32(), rng.normal_f32(), rng.normal_f32(), rng.normal_f32() + 2.0);
        cloud.push(p, Vec3::new(-1.6, -2.2, -1.9), q, 1.5, rgb_to_sh_dc(colour), &[]);
    }
    cloud
}

fn front_camera() -> PinholeCamera {
    PinholeCamera::look_at(Vec3::new(0.0, 0.0, 6.0), Vec3::ZERO, Vec3::Y, WIDTH, HEIGHT, 0.7)
}

#[test]
fn dynamic_splats_are_re_uploaded_when_the_cloud_changes() {
    let Some(mut gpu) = gpu(true) else { return };
    let camera = gpu.look(&front_camera());
    let (a, b) = (blobs(1, 60), blobs(2, 90));
    let entity = gpu.app.world_mut().spawn(DynamicSplats { cloud: a.clone() }).id();
    let first = gpu.frame();
    let db = psnr(&first, &cpu(&a, &camera));
    assert!(db >= MIN_PSNR_DB, "first cloud: PSNR {db:.1} dB");
    gpu.app.world_mut().entity_mut(entity).insert(DynamicSplats { cloud: b.clone() });
    let second = gpu.frame();
    assert!(psnr(&first, &second) < 30.0, "the image did not change with the cloud");
    let db = psnr(&second, &cpu(&b, &camera));
    assert!(db >= MIN_PSNR_DB, "changed cloud: PSNR {db:.1} dB");
    // In-place mutation (the weather plugin's way) is detected too.
    gpu.app.world_mut().get_mut::<DynamicSplats>(entity).expect("component").cloud = a.clone();
    let third = gpu.frame();
    assert!(psnr(&third, &first) >= MIN_PSNR_DB, "mutating back to the first cloud restores its image");
}

#[test]
fn an_opaque_mesh_hides_splats_behind_it_and_not_in_front() {
    let Some(mut gpu) = gpu(true) else { return };
    gpu.look(&front_camera());
    // One opaque red splat at the origin, 6 m from the camera: σ = 0.8 m ≈ 17 px.
    let mut splat = GaussianCloud::with_degree(0);
    splat.push(Vec3::ZERO, Vec3::splat(0.8f32.ln()), Quat::IDENTITY, 8.0, rgb_to_sh_dc(Vec3::X), &[]);
    gpu.add_cloud(splat, Transform::IDENTITY);
    let world = gpu.app.world_mut();
    let mesh = world.resource_mut::<Assets<Mesh>>().add(Cuboid::new(0.6, 0.6, 0.1));
    let material = world.resource_mut::<Assets<StandardMaterial>>().add(StandardMaterial {
        base_color: Color::linear_rgb(0.0, 1.0, 0.0),
        unlit: true,
        ..default()
    });
    let cube = world.spawn((Mesh3d(mesh), MeshMaterial3d(material), Transform::from_xyz(0.0, 0.0, 2.0))).id();
    let centre = |rgba: &[u8]| {
        let i = ((HEIGHT / 2) * WIDTH + WIDTH / 2) as usize * 4;
        [rgba[i], rgba[i + 1], rgba[i + 2]]
    };

    let hidden = gpu.frame();
    assert_eq!(centre(&hidden), [0, 255, 0], "the cube in front hides the splat");
    // Around the cube (half-width ≈ 10 px on screen) the splat still shows.
    let side = ((HEIGHT / 2) * WIDTH + WIDTH / 2 + 14) as usize * 4;
    assert!(hidden[side] > 100 && hidden[side + 1] == 0, "splat beside the cube: {:?}", &hidden[side..side + 3]);

    gpu.app.world_mut().entity_mut(cube).insert(Transform::from_xyz(0.0, 0.0, -2.0));
    let visible = gpu.frame();
    let [r, g, _] = centre(&visible);
    assert!(r > 200 && g < 40, "the splat in front of the cube covers it: {:?}", centre(&visible));
}

#[test]
fn a_non_hdr_camera_renders_close_to_the_cpu_reference() {
    // The Rgba8UnormSrgb main texture re-quantises to 8 bits (sRGB-encoded) after every blend;
    // on the demo scene that still stays within the same bar (47.6 dB measured on lavapipe).
    let Some(mut gpu) = gpu(false) else { return };
    let (cloud, cameras) = demo();
    gpu.add_cloud(cloud.clone(), Transform::IDENTITY);
    let pinhole = gpu.look(&cameras[0]);
    let db = psnr(&gpu.frame(), &cpu(&cloud, &pinhole));
    eprintln!("non-HDR demo scene: PSNR {db:.1} dB");
    assert!(db >= MIN_PSNR_DB, "non-HDR GPU vs CPU PSNR {db:.1} dB");
}

#[test]
fn a_multisampled_camera_renders_the_same_splats() {
    // The draw pipeline follows the view's sample count; a fragment is shaded once per pixel
    // at its centre, so only the few partly covered quad-edge pixels (alpha ≈ 1/255) change.
    let Some(mut gpu) = gpu_with(true, Msaa::Sample4) else { return };
    let (cloud, cameras) = demo();
    gpu.add_cloud(cloud.clone(), Transform::IDENTITY);
    assert_parity(&mut gpu, &cloud, &cameras[..1], "demo scene, 4× MSAA");
}

#[test]
fn radix_sort_matches_a_cpu_sort_of_random_keys() {
    let Some(gpu) = gpu(true) else { return };
    let (device, queue) = gpu.render_device();
    let sort = GpuRadixSort::new(&device);
    let mut rng = SplitMix64::new(42);
    for n in [0usize, 1, 255, 257, 4096, 100_003] {
        // Half the keys from a tiny range, so there are many ties to test stability.
        let keys: Vec<u32> = (0..n)
            .map(|i| if i % 2 == 0 { (rng.next_u64() >> 32) as u32 } else { (rng.next_u64() % 7) as u32 })
            .collect();
        let values: Vec<u32> = (0..n as u32).collect();
        let (got_keys, got_values) = sort.sort_blocking(&device, &queue, &keys, &values).expect("GPU sort");
        let mut want: Vec<(u32, u32)> = keys.iter().copied().zip(values.iter().copied()).collect();
        want.sort_by_key(|(k, _)| *k); // stable
        let (want_keys, want_values): (Vec<u32>, Vec<u32>) = want.into_iter().unzip();
        assert_eq!(got_keys, want_keys, "{n} keys");
        assert_eq!(got_values, want_values, "{n} values: the sort must be stable");
    }
}

/// Spawns `effect` on the GPU backend and updates the app until it has simulated `frames`
/// frames; `None` (a skip, a failure under CI) when the backend fell back to the CPU.
fn spawn_on_gpu(gpu: &mut Gpu, effect: WeatherEffect, frames: u32) -> Option<(Entity, WeatherStats)> {
    let e = gpu.app.world_mut().spawn(WeatherEffect { backend: WeatherBackend::Gpu, ..effect }).id();
    let stats = |app: &App| app.world().get::<WeatherStats>(e).expect("stats").clone();
    for _ in 0..20_000 {
        gpu.app.update();
        if stats(&gpu.app).frame >= frames {
            break;
        }
    }
    let s = stats(&gpu.app);
    if !s.backend.starts_with("GPU") {
        assert!(!common::in_ci(), "CI=true but the GPU backend fell back: {}", s.backend);
        eprintln!("skipping: {}", s.backend);
        return None;
    }
    eprintln!("backend: {}", s.backend);
    Some((e, s))
}

/// The live weather's GPU backend in an app that renders runs the MPM on Bevy's own render
/// device (one device for the solver and the splats), not on a second headless one, and draws
/// the moving particles in place: the particles child holds `GpuResidentSplats` (one slot
/// per moving flake, written by the look kernel, nothing read back), and those are what the
/// renderer shows — the falling snow disappears from the image when they are taken away.
#[test]
fn the_gpu_weather_backend_runs_on_bevys_render_device_and_draws_in_place() {
    use bevy_splat_weather::plugin::{DynamicSplats, GpuResidentSplats};
    let Some(mut gpu) = gpu(false) else { return };
    let step = |app: &mut App, ms: u64| {
        app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(ms)));
    };
    step(&mut gpu.app, 4);
    let mut preset = bevy_splat_weather::effects::builtin_preset("snowfall").expect("snowfall");
    preset.grid_resolution = 32;
    preset.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(400);
    preset.appearance.active.warmup_frames = 0;
    let handle = gpu.app.world_mut().resource_mut::<Assets<WeatherPreset>>().add(WeatherPreset(preset));
    let Some((effect, s)) = spawn_on_gpu(&mut gpu, WeatherEffect { seed: 3, ..WeatherEffect::new(handle) }, 6) else {
        return;
    };
    let stats = |app: &App| app.world().get::<WeatherStats>(effect).expect("stats").clone();
    assert!(s.backend.ends_with("Bevy's render device, drawn in place, stepped in the render world"), "{}", s.backend);
    assert!(s.frame >= 6 && s.emitted > 0 && s.live > 0 && s.last_error.is_none(), "{s:?}");
    // Stop the clock so the image settles, then look at the box from the front.
    step(&mut gpu.app, 0);
    gpu.app.update();
    let world = gpu.app.world_mut();
    let mut residents = world.query::<(Entity, &GpuResidentSplats, &DynamicSplats)>();
    let (child, count, cpu_cloud) =
        residents.iter(world).map(|(e, r, d)| (e, r.count, d.cloud.len())).next().expect("a resident child");
    let s = stats(&gpu.app);
    assert_eq!(count as usize, s.live, "one slot per moving flake (snow has no clones)");
    assert_eq!(cpu_cloud, 0, "nothing drawn from the CPU");
    assert_eq!(s.particles_drawn, s.collided + s.live, "{s:?}");
    let collided = s.collided;
    let camera = Transform::from_xyz(0.5, 0.45, 2.2).looking_at(Vec3::new(0.5, 0.45, 0.5), Vec3::Y);
    gpu.app.world_mut().entity_mut(gpu.camera).insert(camera);
    let with = coverage(&gpu.frame());
    gpu.app.world_mut().entity_mut(child).remove::<GpuResidentSplats>();
    let without = coverage(&gpu.frame());
    eprintln!("coverage with the resident splats {with:.4}, without {without:.4} ({count} slots, {collided} collided)");
    assert!(with > 0.002 && with > 2.0 * without + 1e-4, "the falling snow comes from the resident buffers");
}

/// The count of the resident splats on the effect's collided child (`collided`) or on its
/// particles child, if it has them.
fn resident_count(app: &mut App, collided: bool) -> Option<u32> {
    use bevy_splat_weather::plugin::{GpuResidentSplats, WeatherCollided, WeatherParticles};
    let world = app.world_mut();
    let mut q = world.query::<(&GpuResidentSplats, Has<WeatherCollided>, Has<WeatherParticles>)>();
    q.iter(world).find(|(_, c, p)| *c == collided && *p != collided).map(|(r, ..)| r.count)
}

/// Whether a running effect fell back from the GPU backend (a skip, said; a failure under CI).
fn fell_back(s: &WeatherStats) -> bool {
    let fell = !s.backend.starts_with("GPU") && s.running;
    if fell {
        assert!(!common::in_ci(), "CI=true but the GPU backend fell back: {}", s.backend);
        eprintln!("skipping: {}", s.backend);
    }
    fell
}

/// A snowfall at 32³ with `per_batch` flakes per frame from a band just above the ground (so
/// the snow lands within a few dozen frames), drawn at full opacity from its first frame.
fn low_snowfall(per_batch: u32) -> bevy_splat_weather::effects::EffectPreset {
    let mut preset = bevy_splat_weather::effects::builtin_preset("snowfall").expect("snowfall");
    preset.grid_resolution = 32;
    preset.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(per_batch);
    preset.emitter.region.min = Vec3::new(0.25, 0.12, 0.25);
    preset.emitter.region.max = Vec3::new(0.75, 0.16, 0.75);
    preset.appearance.active.warmup_frames = 0;
    preset
}

/// On Bevy's render device the collided snow is drawn in place too: each frame's collided
/// Gaussians are appended on the GPU to the resident splats of the `WeatherCollided` child
/// (one slot per collided flake drawn), the particles child's `DynamicSplats` stay empty and
/// untouched (no Gaussian is uploaded per frame), and endless mode recycles the oldest
/// collided snow on the GPU so the drawn count keeps within the budget over 2,000 frames
/// (checked every frame for 150 frames, then every 4, when each update's four frames go in
/// flight back to back and are drawn once all are collected); the settled snow shows in the
/// image.
#[test]
fn the_gpu_weather_draws_the_collided_snow_in_place_within_the_endless_budget() {
    use bevy_splat_weather::plugin::{EndlessSettings, WeatherCollided, WeatherParticles};
    let Some(mut gpu) = gpu(false) else { return };
    gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(4)));
    let mut preset = low_snowfall(150);
    preset.appearance.edge_fade = 0.0;
    let budget = 1_200;
    let handle = gpu.app.world_mut().resource_mut::<Assets<WeatherPreset>>().add(WeatherPreset(preset));
    let effect = gpu
        .app
        .world_mut()
        .spawn(WeatherEffect {
            seed: 4,
            backend: WeatherBackend::Gpu,
            endless: Some(EndlessSettings { particle_budget: budget }),
            ..WeatherEffect::new(handle)
        })
        .id();
    let stats = |app: &App| app.world().get::<WeatherStats>(effect).expect("stats").clone();
    let resident = resident_count;
    let (mut last, mut max_drawn, mut ticks, mut deepest) = (0, 0, None, 0);
    for _ in 0..4_000 {
        gpu.app.update();
        let s = stats(&gpu.app);
        if fell_back(&s) {
            return;
        }
        deepest = deepest.max(s.frames_in_flight);
        if s.frame == last {
            continue;
        }
        last = s.frame;
        assert!(s.last_error.is_none(), "{s:?}");
        assert!(s.particles_drawn <= budget, "frame {}: {} drawn, budget {budget}", s.frame, s.particles_drawn);
        max_drawn = max_drawn.max(s.particles_drawn);
        assert_eq!(resident(&mut gpu.app, false).unwrap_or(0) as usize, s.live, "frame {}: moving slots", s.frame);
        assert_eq!(resident(&mut gpu.app, true).unwrap_or(0) as usize, s.collided, "frame {}: collided slots", s.frame);
        assert_eq!(s.particles_drawn, s.live + s.collided, "frame {}", s.frame);
        let world = gpu.app.world_mut();
        let mut q = world.query_filtered::<Ref<DynamicSplats>, With<WeatherParticles>>();
        let splats = q.single(world).expect("one particles child");
        assert!(splats.cloud.is_empty(), "drawn in place: no CPU cloud");
        let changed = splats.last_changed();
        match ticks {
            None if s.frame > 2 => ticks = Some(changed),
            Some(t) => assert_eq!(changed, t, "frame {}: the CPU cloud was written again", s.frame),
            None => {}
        }
        if s.frame >= 2_000 {
            break;
        }
        if s.frame == 150 {
            // Checked after every frame so far; from here after every 4 (4 ticks per update:
            // the rendering of each update is what costs on lavapipe).
            gpu.app
                .insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(16)));
        }
    }
    let s = stats(&gpu.app);
    eprintln!(
        "{}: {} frames, {} emitted, {} collided, {} recycled, at most {max_drawn} drawn",
        s.backend, s.frame, s.emitted, s.collided_total, s.recycled
    );
    assert!(s.backend.contains("drawn in place"), "{}", s.backend);
    assert!(s.frame >= 2_000, "{s:?}");
    assert_eq!(deepest, 4, "an update's four frames were in flight at once");
    assert!(s.recycled > 0 && s.collided > 0, "the oldest collided snow was recycled, the rest stays: {s:?}");
    assert!(max_drawn > budget * 3 / 4, "the budget is used: at most {max_drawn}");
    assert_eq!(s.collided_total, s.recycled + s.collided as u64, "drawn = collided − recycled (none left the box)");
    // Stop the clock, look down at the ground, and take the collided snow away.
    gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::ZERO));
    let camera = Transform::from_xyz(0.5, 0.9, 1.1).looking_at(Vec3::new(0.5, 0.0, 0.5), Vec3::Y);
    gpu.app.world_mut().entity_mut(gpu.camera).insert(camera);
    let with = coverage(&gpu.frame());
    let world = gpu.app.world_mut();
    let mut q = world.query_filtered::<Entity, With<WeatherCollided>>();
    let child = q.single(world).expect("one collided child");
    world.entity_mut(child).insert(Visibility::Hidden);
    let without = coverage(&gpu.frame());
    eprintln!("coverage with the collided child {with:.4}, without {without:.4}");
    assert!(with > without + 0.01, "the settled snow comes from the collided child's resident buffers");
}

/// A baked effect whose networks are wider than the GPU kernels take (more multiply-adds per
/// row than `dynamics::gpu::MAX_ROW_WORK`) still runs its MPM on the GPU, with the networks
/// on the CPU and the weather read back, and the backend says why.
#[test]
fn a_bake_too_wide_for_the_gpu_kernels_plays_on_the_cpu_and_says_why() {
    use bevy_splat_weather::bake::BakedEffect;
    use bevy_splat_weather::dynamics::{DynamicsConfig, NeuralDynamics};
    use bevy_splat_weather::plugin::BakedWeather;
    let Some(mut gpu) = gpu(false) else { return };
    gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(4)));
    let mut preset = bevy_splat_weather::effects::builtin_preset("snowfall").expect("snowfall");
    preset.grid_resolution = 32;
    preset.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(100);
    let dynamics = NeuralDynamics::new(DynamicsConfig { hidden: 240, ..DynamicsConfig::default() }, 3);
    let baked = BakedEffect::new(preset, dynamics, common::baked::metadata());
    let baked = gpu.app.world_mut().resource_mut::<Assets<BakedWeather>>().add(BakedWeather(baked));
    let Some((_, s)) = spawn_on_gpu(&mut gpu, WeatherEffect { seed: 2, ..WeatherEffect::baked(baked) }, 4) else {
        return;
    };
    assert!(s.backend.contains("read back: ") && s.backend.contains("verified on the GPU"), "{}", s.backend);
    assert!(s.frame >= 4 && s.live > 0 && s.last_error.is_none(), "{s:?}");
}

/// Mean of blue minus red over the covered pixels, and how many are covered.
fn blueness(rgba: &[u8]) -> (f64, usize) {
    let covered: Vec<&[u8]> = rgba.chunks(4).filter(|p| p[..3].iter().any(|&c| c > 8)).collect();
    let sum: f64 = covered.iter().map(|p| f64::from(p[2]) - f64::from(p[0])).sum();
    (sum / covered.len().max(1) as f64, covered.len())
}

/// A baked snowfall on Bevy's render device runs its networks on the GPU as well
/// (`dynamics::GpuRecurrence`) and is drawn in place: the backend says so, the moving and the
/// collided snow are resident splats (one slot per moving flake, one per collided one) with
/// no CPU cloud, the frames of an update are submitted back to back as without a bake, and
/// the networks' work shows in the image — they turn every flake and every
/// collided Gaussian bluer each frame, and the baked snow is clearly bluer than the same
/// physics (same seed) drawn without them.
#[test]
fn a_baked_effect_runs_its_networks_on_the_gpu_and_draws_in_place() {
    use bevy_splat_weather::bake::BakedEffect;
    use bevy_splat_weather::dynamics::{DynamicsConfig, NeuralDynamics};
    use bevy_splat_weather::plugin::{
        BakedWeather, DynamicSplats, GpuResidentSplats, WeatherCollided, WeatherParticles,
    };
    let Some(mut gpu) = gpu(false) else { return };
    gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(4)));
    let mut preset = bevy_splat_weather::effects::builtin_preset("snowfall").expect("snowfall");
    preset.grid_resolution = 32;
    preset.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(200);
    preset.emitter.region.min = Vec3::new(0.25, 0.12, 0.25);
    preset.emitter.region.max = Vec3::new(0.75, 0.3, 0.75);
    preset.appearance.active.warmup_frames = 0;
    let mut dynamics = NeuralDynamics::new(DynamicsConfig::default(), 3);
    dynamics.active.mlp.appearance_head.bias[4..7].copy_from_slice(&[-0.03, -0.03, 0.0]);
    dynamics.collided.mlp.appearance_head.bias[4..7].copy_from_slice(&[-0.03, -0.03, 0.0]);
    let baked = BakedEffect::new(preset.clone(), dynamics, common::baked::metadata());
    let baked = gpu.app.world_mut().resource_mut::<Assets<BakedWeather>>().add(BakedWeather(baked));
    let plain = gpu.app.world_mut().resource_mut::<Assets<WeatherPreset>>().add(WeatherPreset(preset));
    let camera = Transform::from_xyz(0.5, 0.35, 2.2).looking_at(Vec3::new(0.5, 0.2, 0.5), Vec3::Y);
    gpu.app.world_mut().entity_mut(gpu.camera).insert(camera);
    let frames = 40;
    let run = |gpu: &mut Gpu, effect: WeatherEffect| -> Option<(WeatherStats, (f64, usize))> {
        gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(4)));
        let (e, s) = spawn_on_gpu(gpu, WeatherEffect { seed: 5, ..effect }, frames)?;
        let stats = |app: &App| app.world().get::<WeatherStats>(e).expect("stats").clone();
        assert!(s.backend.contains("drawn in place"), "{}", s.backend);
        assert!(s.last_error.is_none() && s.collided > 0 && s.live > 0, "{s:?}");
        // An update owing four ticks submits their frames back to back, baked or not (the
        // recurrence follows each frame on the device).
        gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(16)));
        let mut deepest = 0;
        for _ in 0..3 {
            gpu.app.update();
            deepest = deepest.max(stats(&gpu.app).frames_in_flight);
        }
        assert_eq!(deepest, 4, "four frames in flight at once");
        gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::ZERO));
        gpu.app.update();
        let s = stats(&gpu.app);
        let world = gpu.app.world_mut();
        let mut q = world.query::<(&GpuResidentSplats, Has<WeatherCollided>, Has<WeatherParticles>)>();
        let mut count =
            |collided: bool| q.iter(world).find(|(_, c, _)| *c == collided).map_or(0, |(r, ..)| r.count as usize);
        let (moving, collided) = (count(false), count(true));
        assert_eq!((moving, collided), (s.live, s.collided), "one resident slot per flake");
        let mut q = world.query_filtered::<&DynamicSplats, With<WeatherParticles>>();
        assert!(q.single(world).expect("one particles child").cloud.is_empty(), "no CPU cloud");
        let image = blueness(&gpu.frame());
        gpu.app.world_mut().entity_mut(e).despawn();
        Some((s, image))
    };
    let Some((b, baked_image)) = run(&mut gpu, WeatherEffect::baked(baked)) else { return };
    let Some((p, plain_image)) = run(&mut gpu, WeatherEffect::new(plain)) else { return };
    eprintln!("baked {b:?}: blueness {baked_image:?}; plain {p:?}: {plain_image:?}");
    assert!(b.baked.is_some() && p.baked.is_none(), "{:?} / {:?}", b.baked, p.baked);
    assert!(baked_image.1 > 200 && plain_image.1 > 200, "the snow covers the image");
    assert!(baked_image.0 > plain_image.0 + 20.0, "the networks turned the snow blue on the GPU");
}

/// A weathered scene is shaded by the projection as it draws (`SplatShading` on the asset's
/// instance): the demo scene under a wetness grid and a snow cover grid
/// (`SurfaceShading::sample`: smooth made-up patterns over the scene's box) renders within the parity PSNR
/// of the CPU reference drawing `SurfaceShading::apply`'s baked copy — and visibly unlike the
/// scene as captured, so the shading is really applied.
#[test]
fn surface_shading_in_the_projection_matches_the_cpu_weathered_scene() {
    use bevy_splat_weather::effects::shading::SurfaceShading;
    use bevy_splat_weather::plugin::SplatShading;
    let Some(mut gpu) = gpu(true) else { return };
    let (cloud, cameras) = demo();
    let shading = SurfaceShading::sample(cloud.bounds().expect("bounds"));
    assert!(shading.wetness.is_some() && shading.cover.is_some() && !shading.is_clear());
    let weathered = shading.apply(&cloud);
    let instance = gpu.add_cloud(cloud.clone(), Transform::IDENTITY);
    gpu.app.world_mut().entity_mut(instance).insert(SplatShading(shading));
    for (k, camera) in cameras.iter().enumerate() {
        let pinhole = gpu.look(camera);
        let got = gpu.frame();
        let want = cpu(&weathered, &pinhole);
        let plain = cpu(&cloud, &pinhole);
        let (db, unlike) = (psnr(&got, &want), psnr(&got, &plain));
        eprintln!(
            "weathered demo scene, view {k}: PSNR {db:.1} dB against the CPU's weathered copy, {unlike:.1} dB against the plain scene"
        );
        assert!(db >= MIN_PSNR_DB, "view {k}: {db:.1} dB");
        assert!(unlike < MIN_PSNR_DB - 15.0, "view {k}: the shading changes the image ({unlike:.1} dB)");
    }
}

/// Rain and snow on Bevy's render device change the scene from the grids their own frames
/// deposit there (`effects::gpu_surface`; their parity with the CPU grids is
/// `the_gpu_surface_grids_are_the_cpu_grids_of_the_same_landings`): the scene child carries
/// `GpuResidentShading` — the GPU weather's wetness or cover values, given once — and no
/// `SplatShading`, so no grid is uploaded as it changes; the image it gives equals the same
/// scene shaded from an upload of those grids (`WeatherEffectState::shading`, read back), so
/// the projection binds the resident values in the right layout, and it differs from the
/// scene as captured — rain darkens it, snow whitens it — so it really reads what the kernels
/// deposited.
#[test]
fn rain_and_snow_on_the_gpu_weather_the_scene_from_the_grids_they_deposit_in_place() {
    use bevy_splat_weather::mesh::{CollisionMesh, box_mesh};
    use bevy_splat_weather::plugin::{
        CollisionMeshAsset, GpuResidentShading, SplatShading, WeatherCollided, WeatherEffectState, WeatherParticles,
        WeatherScene,
    };
    let Some(mut gpu) = gpu(false) else { return };
    // A pale ground patch with a block on it, and the block's collision mesh over a slab.
    let mut cloud = GaussianCloud::with_degree(0);
    let n = 48;
    for i in 1..n {
        for k in 1..n {
            let (x, z) = (i as f32 / n as f32, k as f32 / n as f32);
            let y = if (0.3..=0.7).contains(&x) && (0.3..=0.7).contains(&z) { 0.2 } else { 0.0 };
            let dc = rgb_to_sh_dc(Vec3::new(0.8, 0.7, 0.6));
            // Flat discs facing up, as a capture's Gaussians on a floor are (the cover whitens
            // what faces up).
            cloud.push(Vec3::new(x, y, z), Vec3::new(-4.2, -7.0, -4.2), Quat::IDENTITY, 3.0, dc, &[]);
        }
    }
    let mut mesh = box_mesh(Vec3::new(0.5, 0.1025, 0.5), Vec3::new(0.2, 0.1025, 0.2), Quat::IDENTITY);
    mesh.append(&box_mesh(Vec3::new(0.5, -0.01, 0.5), Vec3::new(0.5, 0.01, 0.5), Quat::IDENTITY));
    let mesh = CollisionMeshAsset(CollisionMesh::new(mesh).expect("mesh"));
    let world = gpu.app.world_mut();
    let scene = world.resource_mut::<Assets<SplatCloud>>().add(SplatCloud { cloud, format: SplatFormat::InriaPly });
    let mesh = world.resource_mut::<Assets<CollisionMeshAsset>>().add(mesh);
    // +1: the weather darkens the scene (rain's wetness), −1: it whitens it (snow's cover).
    for (name, darkens) in [("rainfall", 1), ("snowfall", -1)] {
        gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(4)));
        let mut preset = bevy_splat_weather::effects::builtin_preset(name).expect("preset");
        preset.grid_resolution = 32;
        preset.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(400);
        preset.emitter.region.min = Vec3::new(0.1, 0.14, 0.1);
        preset.emitter.region.max = Vec3::new(0.9, 0.2, 0.9);
        if let Some(cover) = preset.collision.cover.as_mut() {
            // A full cover after 0.1 s of snowfall (25 frames), so the 40 frames show it.
            cover.full_seconds = 0.1;
        }
        let handle = gpu.app.world_mut().resource_mut::<Assets<WeatherPreset>>().add(WeatherPreset(preset));
        let effect = WeatherEffect {
            scene: Some(scene.clone()),
            mesh: Some(mesh.clone()),
            draw_scene: true,
            seed: 5,
            ..WeatherEffect::new(handle)
        };
        let Some((e, s)) = spawn_on_gpu(&mut gpu, effect, 40) else { return };
        assert!(s.backend.contains("drawn in place"), "{name}: {}", s.backend);
        assert!(s.collided_total > 1_000 && s.last_error.is_none(), "{name}: {s:?}");
        // Stop the clock, hide the weather itself and look down at the block.
        gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::ZERO));
        let camera = Transform::from_xyz(0.5, 1.3, 1.2).looking_at(Vec3::new(0.5, 0.1, 0.5), Vec3::Y);
        gpu.app.world_mut().entity_mut(gpu.camera).insert(camera);
        gpu.app.update();
        let world = gpu.app.world_mut();
        let mut weather = world.query_filtered::<Entity, Or<(With<WeatherParticles>, With<WeatherCollided>)>>();
        for d in weather.iter(world).collect::<Vec<_>>() {
            world.entity_mut(d).insert(Visibility::Hidden);
        }
        let mut q = world.query_filtered::<(Entity, Has<GpuResidentShading>, Has<SplatShading>), With<WeatherScene>>();
        let (child, resident, uploaded) = q.single(world).expect("one scene child");
        assert!(resident && !uploaded, "{name}: the scene is shaded from the GPU frames' own grids");
        let on_gpu = gpu.frame();
        let twin = gpu.app.world().get::<WeatherEffectState>(e).and_then(WeatherEffectState::shading).expect("shading");
        let grid = if darkens > 0 { &twin.wetness } else { &twin.cover };
        let top = grid.as_ref().map_or(0.0, |g| g.values.iter().fold(0.0f32, |m, &v| m.max(v)));
        eprintln!("{name}: largest grid value {top}");
        assert!(top > 0.0, "{name}: the landings raised the grid");
        gpu.app.world_mut().entity_mut(child).remove::<GpuResidentShading>().insert(SplatShading(twin));
        let uploaded = gpu.frame();
        gpu.app.world_mut().entity_mut(child).remove::<SplatShading>();
        let plain = gpu.frame();
        let (same, unlike) = (psnr(&on_gpu, &uploaded), psnr(&on_gpu, &plain));
        // Pixels the weather made darker (rain) or lighter (snow) by 3 or more 8-bit levels.
        let changed = |img: &[u8]| {
            img.chunks(4)
                .zip(plain.chunks(4))
                .filter(|(w, d)| (0..3).all(|c| darkens * (i32::from(d[c]) - i32::from(w[c])) >= 3))
                .count()
        };
        let (on, up) = (changed(&on_gpu), changed(&uploaded));
        eprintln!(
            "{name}: {same:.1} dB against the uploaded grids' shading, {unlike:.1} dB against the plain scene; {on} / {up} pixels changed ({s:?})"
        );
        assert!(same >= 50.0, "{name}: the resident grids shade as their upload: {same:.1} dB");
        assert!(
            on > 100,
            "{name}: the weather changes the image: {on} pixels ({unlike:.1} dB against the plain scene)"
        );
        assert!(on.abs_diff(up) <= up / 50, "{name}: {on} vs {up} pixels changed");
        gpu.app.world_mut().entity_mut(e).despawn();
    }
}

/// With `overlap_gpu_frames` (the default) a GPU run keeps one frame in flight: each fixed
/// tick collects the frame the last tick submitted, then submits the next, and a frame the
/// device has not finished by the next update skips the tick instead of being waited for
/// (the rule is unit-tested in `plugin::weather::step`). At one tick per update the app
/// then blocks on the device at most once, for the first frame's signal speed, and the
/// frames are the same weather: every frame's emitted, collided and live counts and its
/// drawn slots are equal whether the frames overlap or are waited for, and whether the run
/// is stepped in the render world (the default for a run drawn in place) or in the main
/// world's `FixedUpdate`. (Lavapipe runs a submission inside `queue.submit`, so the runs that
/// wait rarely find the device busy either: the waits saved show on a real GPU only.)
#[test]
fn overlapped_gpu_frames_do_not_wait_on_the_device_and_simulate_the_same_weather() {
    use bevy_splat_weather::plugin::{STEPPED_IN_RENDER_WORLD, WeatherSettings};
    use std::collections::BTreeMap;
    const FRAMES: u32 = 40;
    let mut runs = Vec::new();
    for (overlap, in_render_world) in [(true, true), (true, false), (false, true), (false, false)] {
        let Some(mut gpu) = gpu(false) else { return };
        gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(4)));
        {
            let mut settings = gpu.app.world_mut().resource_mut::<WeatherSettings>();
            settings.max_steps_per_update = 1;
            settings.overlap_gpu_frames = overlap;
            settings.step_in_render_world = in_render_world;
        }
        // Few enough flakes that the buffers never grow (a growth reads the state back).
        let preset = low_snowfall(60);
        let handle = gpu.app.world_mut().resource_mut::<Assets<WeatherPreset>>().add(WeatherPreset(preset));
        let effect = WeatherEffect { seed: 5, backend: WeatherBackend::Gpu, ..WeatherEffect::new(handle) };
        let e = gpu.app.world_mut().spawn(effect).id();
        let stats = |app: &App| app.world().get::<WeatherStats>(e).expect("stats").clone();
        let resident = |app: &mut App, collided: bool| resident_count(app, collided).unwrap_or(0);
        let mut frames = BTreeMap::new();
        for _ in 0..2_000 {
            gpu.app.update();
            let s = stats(&gpu.app);
            if fell_back(&s) {
                return;
            }
            assert!(s.last_error.is_none(), "{s:?}");
            if s.frame > 0 {
                let drawn = (resident(&mut gpu.app, false), resident(&mut gpu.app, true));
                frames.insert(s.frame, (s.emitted, s.collided_total, s.live, drawn));
            }
            if s.frame >= FRAMES {
                break;
            }
        }
        let s = stats(&gpu.app);
        let mode = format!("overlap {overlap}, render world {in_render_world}");
        eprintln!(
            "{mode}: {} frames, {} emitted, {} collided; {} device waits, {} busy ticks ({})",
            s.frame, s.emitted, s.collided_total, s.device_waits, s.busy_ticks, s.backend
        );
        assert!(s.backend.contains("drawn in place"), "{}", s.backend);
        assert_eq!(s.backend.ends_with(STEPPED_IN_RENDER_WORLD), in_render_world, "{mode}: {}", s.backend);
        assert!(s.collided_total > 0 && s.live > 0, "{s:?}");
        assert_eq!(frames.len(), FRAMES as usize, "{mode}: every frame was seen once");
        if overlap {
            assert!(s.device_waits <= 1, "{mode}: {} waits with one frame in flight", s.device_waits);
        }
        runs.push((mode, frames));
    }
    let (first, frames) = &runs[0];
    for (mode, other) in &runs[1..] {
        assert!(other == frames, "the frames of {mode} differ from those of {first}");
    }
}

/// A run drawn in place on Bevy's device is stepped in the render world: the main world's
/// fixed ticks only count — run on their own, without the render world, ten of them simulate
/// nothing — and the next render frame runs the ticks owed, at most `max_steps_per_update`
/// however many were counted: each submits a frame (or is skipped as busy), back to back
/// behind the ones in flight, without waiting on the device, and the render frame after
/// collects them all; both reach the main world's stats with the next publish.
#[test]
fn a_run_drawn_in_place_is_stepped_in_the_render_world() {
    use bevy_splat_weather::plugin::{STEPPED_IN_RENDER_WORLD, WeatherSettings};
    let Some(mut gpu) = gpu(false) else { return };
    gpu.app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(4)));
    let max_steps = gpu.app.world().resource::<WeatherSettings>().max_steps_per_update;
    let mut preset = bevy_splat_weather::effects::builtin_preset("snowfall").expect("snowfall");
    preset.grid_resolution = 32;
    preset.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(100);
    let handle = gpu.app.world_mut().resource_mut::<Assets<WeatherPreset>>().add(WeatherPreset(preset));
    let Some((e, s)) = spawn_on_gpu(&mut gpu, WeatherEffect { seed: 2, ..WeatherEffect::new(handle) }, 3) else {
        return;
    };
    assert!(s.backend.ends_with(STEPPED_IN_RENDER_WORLD), "{}", s.backend);
    let stats = |app: &App| app.world().get::<WeatherStats>(e).expect("stats").clone();
    // Take any report the last render frame left, then tick the main world alone.
    gpu.app.world_mut().run_schedule(Update);
    let before = stats(&gpu.app);
    for _ in 0..10 {
        gpu.app.world_mut().run_schedule(FixedUpdate);
        gpu.app.world_mut().run_schedule(Update);
    }
    assert_eq!(stats(&gpu.app).frame, before.frame, "the main world's ticks simulate nothing");
    // The render frame of this update simulates what is owed; the next update publishes it.
    gpu.app.update();
    gpu.app.world_mut().run_schedule(Update);
    let after = stats(&gpu.app);
    let collected = after.frame - before.frame;
    let busy = after.busy_ticks - before.busy_ticks;
    eprintln!(
        "{collected} frames collected, {} in flight and {busy} ticks busy of {max_steps} owed ({})",
        after.frames_in_flight, after.backend
    );
    // Every tick not skipped submitted one frame.
    let submitted = u64::from(max_steps) - busy;
    assert_eq!(
        u64::from(collected) + after.frames_in_flight as u64,
        before.frames_in_flight as u64 + submitted,
        "{before:?} → {after:?}"
    );
    if busy == 0 {
        assert_eq!(after.frames_in_flight, max_steps as usize, "one update's frames go in flight back to back");
    }
    assert_eq!(after.device_waits, before.device_waits, "no tick waited on the device");
    assert!(after.last_error.is_none(), "{after:?}");
    // The next render frame collects them, the last one drawn in place.
    gpu.app.update();
    gpu.app.world_mut().run_schedule(Update);
    let next = stats(&gpu.app);
    assert!(next.frame >= after.frame + after.frames_in_flight as u32, "{after:?} → {next:?}");
    assert!(next.frame > before.frame && next.last_error.is_none(), "{next:?}");
}

/// With Bevy's pipelined rendering (a windowed app's default: the render world runs on its own
/// thread beside the main world's next update), a run stepped in the render world still
/// simulates and publishes its frames, and the effect can be despawned with a frame in flight
/// and a new one spawned in its place, which runs from frame 0 — no deadlock between the
/// threads, no lost or doubled run.
#[test]
fn a_run_stepped_in_the_render_world_survives_pipelined_rendering_and_despawning() {
    use bevy::render::pipelined_rendering::PipelinedRenderingPlugin;
    use bevy_splat_weather::plugin::STEPPED_IN_RENDER_WORLD;
    let _lock = GPU_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let built = catch_unwind(AssertUnwindSafe(|| {
        let mut app = App::new();
        app.add_plugins(bevy_splat_weather::plugin::headless_plugins().enable::<PipelinedRenderingPlugin>())
            .add_plugins((SplatAssetPlugin, SplatRenderPlugin, WeatherPresetPlugin, WeatherPlugin::default()));
        app.finish();
        app.cleanup();
        app
    }));
    let Ok(mut app) = built else {
        assert!(!common::in_ci(), "CI=true but no GPU adapter could be created");
        eprintln!("skipping: no GPU adapter");
        return;
    };
    app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(4)));
    let handle = app.world_mut().resource_mut::<Assets<WeatherPreset>>().add(WeatherPreset(low_snowfall(60)));
    let spawn = |app: &mut App| {
        let effect = WeatherEffect { seed: 9, backend: WeatherBackend::Gpu, ..WeatherEffect::new(handle.clone()) };
        app.world_mut().spawn(effect).id()
    };
    let run_to = |app: &mut App, e: Entity, frames: u32| -> Option<WeatherStats> {
        for _ in 0..2_000 {
            app.update();
            let s = app.world().get::<WeatherStats>(e).expect("stats").clone();
            if fell_back(&s) {
                return None;
            }
            assert!(s.last_error.is_none(), "{s:?}");
            if s.frame >= frames {
                return Some(s);
            }
        }
        panic!("the effect did not reach frame {frames}");
    };
    let first = spawn(&mut app);
    let Some(before) = run_to(&mut app, first, 20) else { return };
    assert!(before.backend.ends_with(STEPPED_IN_RENDER_WORLD), "{}", before.backend);
    // Despawned with a frame in flight on the render thread.
    app.world_mut().entity_mut(first).despawn();
    for _ in 0..5 {
        app.update();
    }
    let second = spawn(&mut app);
    let Some(s) = run_to(&mut app, second, 20) else { return };
    assert!(s.builds == 1 && s.frame >= 20 && s.emitted > 0, "{s:?}");
    if s.frame == before.frame {
        assert_eq!((s.emitted, s.collided_total), (before.emitted, before.collided_total), "the same run again");
    }
    let world = app.world_mut();
    let effects = world.query::<&WeatherEffect>().iter(world).count();
    assert_eq!(effects, 1, "the despawned effect is gone");
}
