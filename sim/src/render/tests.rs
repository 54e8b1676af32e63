//! End-to-end rendering tests.

use super::*;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::sync::Arc;

const RED: [u8; 3] = [220, 20, 20];
const BLUE: [u8; 3] = [20, 20, 220];
const W: u32 = 64;
const H: u32 = 48;

fn pinhole() -> CameraIntrinsics {
    CameraIntrinsics::pinhole(W, H, 90.0)
}

fn at(x: f32, y: f32, z: f32) -> Isometry3<f32> {
    Isometry3::translation(x, y, z)
}

fn cube(half: f32) -> Arc<Mesh> {
    Arc::new(Mesh::cuboid(Vector3::repeat(half)))
}

fn px(img: &[u8], x: u32, y: u32) -> [u8; 3] {
    let i = ((y * W + x) * 3) as usize;
    [img[i], img[i + 1], img[i + 2]]
}

fn is_red(c: [u8; 3]) -> bool {
    c[0] > 80 && c[1] < 40 && c[2] < 40
}

fn is_blue(c: [u8; 3]) -> bool {
    c[2] > 80 && c[0] < 40 && c[1] < 40
}

/// Centroid (x, y) and count of pixels matching `pred`.
fn centroid(img: &[u8], w: u32, pred: impl Fn([u8; 3]) -> bool) -> (f32, f32, usize) {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0);
    for (i, c) in img.chunks_exact(3).enumerate() {
        if pred([c[0], c[1], c[2]]) {
            sx += (i as u32 % w) as f32 + 0.5;
            sy += (i as u32 / w) as f32 + 0.5;
            n += 1;
        }
    }
    (sx / n.max(1) as f32, sy / n.max(1) as f32, n)
}

#[test]
fn red_cube_in_centre_background_in_corners() {
    let mut scene = Scene::new();
    scene.add(cube(0.3), at(2.0, 0.0, 0.0), Material::solid(RED));
    let mut r = Renderer::new();
    let img = r.render(&scene, &Isometry3::identity(), &pinhole()).to_vec();
    assert_eq!(img.len(), (W * H * 3) as usize);
    for (x, y) in [(W / 2, H / 2), (W / 2 - 1, H / 2 - 1), (W / 2 + 2, H / 2 + 3)] {
        assert!(is_red(px(&img, x, y)), "pixel {x},{y} = {:?}", px(&img, x, y));
    }
    for (x, y) in [(0, 0), (W - 1, 0), (0, H - 1), (W - 1, H - 1)] {
        assert_eq!(px(&img, x, y), scene.background);
    }
    // The face at x = 1.7 spans 0.6 m: 0.6 / 1.7 * f(32) = 11.3 pixels wide.
    let (cx, cy, n) = centroid(&img, W, is_red);
    assert!((cx - 32.0).abs() < 0.6 && (cy - 24.0).abs() < 0.6, "centroid {cx},{cy}");
    assert!((100..=150).contains(&n), "{n} red pixels");
}

#[test]
fn depth_test_is_order_independent() {
    let near = (cube(0.2), at(1.5, 0.0, 0.0), Material::solid(BLUE));
    let far = (cube(0.6), at(3.0, 0.0, 0.0), Material::solid(RED));
    for order in [[&near, &far], [&far, &near]] {
        let mut scene = Scene::new();
        for (m, p, mat) in order {
            scene.add(m.clone(), *p, mat.clone());
        }
        let mut r = Renderer::new();
        let img = r.render(&scene, &Isometry3::identity(), &pinhole());
        assert!(is_blue(px(img, W / 2, H / 2)));
        // The far cube shows around the near one.
        assert!(is_red(px(img, W / 2 + 6, H / 2)));
    }
}

#[test]
fn floor_crossing_near_plane_covers_lower_half() {
    // A 10 m floor 0.5 m below the camera: its triangles pass behind the camera.
    let mut scene = Scene::new();
    scene.add(Arc::new(Mesh::plane(5.0, 5.0)), at(0.0, 0.0, -0.5), Material::solid(RED));
    // And a wall whose triangles pass through the camera's side, 0.3 m to the left.
    let wall = Isometry3::from_parts(
        Translation3::new(0.0, 0.3, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::FRAC_PI_2),
    );
    scene.add(Arc::new(Mesh::plane(5.0, 0.2)), wall, Material::solid(BLUE));
    let mut r = Renderer::new();
    let img = r.render(&scene, &Isometry3::identity(), &pinhole());
    // Horizon of the floor's far edge: 0.5 / 5 * f(32) = 3.2 px below the centre.
    for y in 28..H {
        for x in [4, W / 2, W - 1] {
            assert!(is_red(px(img, x, y)) || is_blue(px(img, x, y)), "floor missing at {x},{y}");
        }
    }
    for y in 0..20 {
        assert!(!is_red(px(img, W / 2, y)), "floor above the horizon at row {y}");
    }
    // The wall band (|z| < 0.2) fills the left edge of the image near the centre row.
    assert!(is_blue(px(img, 0, H / 2)));
    assert!(!is_blue(px(img, W - 1, H / 2)));
}

#[test]
fn camera_inside_room_sees_walls_everywhere() {
    let mut scene = Scene::new();
    let room = Arc::new(Mesh::cuboid(Vector3::new(2.0, 1.5, 1.2)).inverted());
    scene.add(room, at(0.0, 0.0, 1.2), Material::new(Texture::Checker { a: RED, b: BLUE, cell: 0.5 }));
    scene.add(cube(0.25), at(0.3, 0.05, 0.3), Material::solid([20, 200, 20])); // camera is nearly touching it
    let mut r = Renderer::new();
    // Camera close to a corner, looking into it.
    let cam = Isometry3::from_parts(Translation3::new(1.9, 1.4, 0.1), UnitQuaternion::from_euler_angles(0.0, 0.2, 0.7));
    // Fisheye fields of view whose corners stay within 90 degrees of the axis (see `Projection`).
    for intr in [pinhole(), CameraIntrinsics::fisheye(W, H, 140.0)] {
        let img = r.render(&scene, &cam, &intr);
        let holes: Vec<usize> =
            img.chunks_exact(3).enumerate().filter(|(_, c)| *c == scene.background).map(|(i, _)| i).collect();
        assert!(holes.is_empty(), "{intr:?}: holes in the room at {:?}", &holes[..holes.len().min(10)]);
    }
}

#[test]
fn image_orientation_left_is_left_up_is_up() {
    let mut r = Renderer::new();
    let mut scene = Scene::new();
    let i = scene.add(cube(0.2), at(2.0, 1.0, 0.0), Material::solid(RED));
    let (cx, cy, n) = centroid(r.render(&scene, &Isometry3::identity(), &pinhole()), W, is_red);
    assert!(n > 0 && cx < W as f32 / 2.0 && (cy - H as f32 / 2.0).abs() < 1.0, "left: {cx},{cy}");
    scene.set_pose(i, at(2.0, 0.0, 0.7));
    let (cx, cy, n) = centroid(r.render(&scene, &Isometry3::identity(), &pinhole()), W, is_red);
    assert!(n > 0 && cy < H as f32 / 2.0 && (cx - W as f32 / 2.0).abs() < 1.0, "up: {cx},{cy}");
    // A camera yawed +90 degrees looks along world +y; world +x is then on its right.
    let yawed = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_euler_angles(0.0, 0.0, std::f32::consts::FRAC_PI_2),
    );
    scene.set_pose(i, at(0.8, 2.0, 0.0));
    let (cx, _, n) = centroid(r.render(&scene, &yawed, &pinhole()), W, is_red);
    assert!(n > 0 && cx > W as f32 / 2.0, "yawed: {cx}");
}

#[test]
fn fisheye_sees_wider_than_pinhole() {
    let mut scene = Scene::new();
    let a = 80f32.to_radians();
    scene.add(cube(0.15), at(2.0 * a.cos(), 2.0 * a.sin(), 0.0), Material::solid(RED));
    let mut r = Renderer::new();
    let (_, _, n_pin) =
        centroid(r.render(&scene, &Isometry3::identity(), &CameraIntrinsics::pinhole(W, W, 90.0)), W, is_red);
    assert_eq!(n_pin, 0);
    let fish = CameraIntrinsics::fisheye(W, W, 180.0);
    let (cx, cy, n) = centroid(r.render(&scene, &Isometry3::identity(), &fish), W, is_red);
    assert!(n > 0, "fisheye misses the object");
    // Equidistant: 80 degrees of 90 is 8/9 of the half width, to the left.
    let expected = W as f32 / 2.0 * (1.0 - 80.0 / 90.0);
    assert!((cx - expected).abs() < 1.5 && (cy - W as f32 / 2.0).abs() < 1.0, "at {cx},{cy}, expected x {expected}");
}

#[test]
fn fisheye_centre_matches_pinhole() {
    // Near the optical axis both models agree: a small cube lands on the same pixels.
    let mut scene = Scene::new();
    scene.add(cube(0.05), at(3.0, 0.0, 0.0), Material::solid(RED));
    let mut r = Renderer::new();
    let (_, _, n_pin) =
        centroid(r.render(&scene, &Isometry3::identity(), &CameraIntrinsics::pinhole(W, W, 90.0)), W, is_red);
    // Same focal length: a 90-degree equidistant image spans 45 degrees per half width at f = W/2/(pi/4).
    let f_pin = W as f32 / 2.0;
    let fov = 2.0 * (W as f32 / 2.0 / f_pin).to_degrees();
    let (cx, cy, n) =
        centroid(r.render(&scene, &Isometry3::identity(), &CameraIntrinsics::fisheye(W, W, fov)), W, is_red);
    assert!(n_pin > 0 && (n as f32 - n_pin as f32).abs() <= 0.3 * n_pin as f32, "{n} vs {n_pin}");
    assert!((cx - 32.0).abs() < 0.5 && (cy - 32.0).abs() < 0.5);
}

#[test]
fn fisheye_skips_hidden_items_whole_and_the_image_stays_the_same() {
    let fish = CameraIntrinsics::fisheye(96, 96, 170.0);
    let wall = Arc::new(Mesh::cuboid(Vector3::new(0.05, 0.6, 0.6)));
    let mut scene = Scene::new();
    scene.add(wall, at(1.0, 0.0, 0.0), Material::solid(BLUE));
    // Peeks out beside the wall: drawn.
    scene.add(cube(0.15), at(2.0, 1.3, 0.0), Material::solid(RED));
    let mut r = Renderer::new();
    let without = r.render(&scene, &Isometry3::identity(), &fish).to_vec();
    assert_eq!(r.items_skipped(), 0);
    assert!(without.chunks_exact(3).any(|c| is_red([c[0], c[1], c[2]])), "the cube beside the wall shows");
    // Behind the wall, some just behind it, one in the camera's view axis far away.
    let behind = [(1.2, 0.0, 0.0), (1.5, 0.3, -0.2), (2.0, -0.4, 0.4), (6.0, 0.0, 0.0)];
    for (x, y, z) in behind {
        scene.add(cube(0.1), at(x, y, z), Material::solid(RED));
    }
    let with = r.render(&scene, &Isometry3::identity(), &fish).to_vec();
    assert_eq!(r.items_skipped(), behind.len(), "every item behind the wall is skipped, the one beside it is not");
    assert!(with == without, "skipping hidden items changed the image");
    // Seen through a pinhole nothing is skipped.
    r.render(&scene, &Isometry3::identity(), &pinhole());
    assert_eq!(r.items_skipped(), 0);
}

#[test]
fn checker_floor_shows_both_colours() {
    let mut scene = Scene::new();
    let tex = Texture::Checker { a: RED, b: BLUE, cell: 0.25 };
    scene.add(Arc::new(Mesh::plane(4.0, 4.0)), Isometry3::identity(), Material::new(tex));
    // Camera 1 m up, pitched 30 degrees down (positive pitch about +y turns +x down).
    let cam = Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::from_euler_angles(0.0, 0.5, 0.0));
    let mut r = Renderer::new();
    let img = r.render(&scene, &cam, &pinhole());
    let (_, _, reds) = centroid(img, W, is_red);
    let (_, _, blues) = centroid(img, W, is_blue);
    let total = (W * H) as usize;
    assert!(reds > total / 5 && blues > total / 5, "{reds} red, {blues} blue of {total}");
    // The plane lies exactly on a checker boundary (z = 0); no speckle: each pixel matches most
    // of its 4-neighbours.
    let mut lonely = 0;
    for y in 1..H - 1 {
        for x in 1..W - 1 {
            let c = is_red(px(img, x, y));
            let same = [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)]
                .iter()
                .filter(|&&(a, b)| is_red(px(img, a, b)) == c)
                .count();
            lonely += (same == 0) as usize;
        }
    }
    assert!(lonely < 10, "{lonely} isolated pixels");
}

#[test]
fn lighting_darkens_faces_away_from_light() {
    let mut scene = Scene::new();
    scene.light_dir = Vector3::new(-1.0, 0.0, 0.0); // towards the camera side
    scene.add(cube(0.3), at(2.0, 0.0, 0.0), Material::solid([200, 200, 200]));
    let mut r = Renderer::new();
    let lit = px(r.render(&scene, &Isometry3::identity(), &pinhole()), W / 2, H / 2);
    scene.light_dir = Vector3::new(1.0, 0.0, 0.0);
    let dark = px(r.render(&scene, &Isometry3::identity(), &pinhole()), W / 2, H / 2);
    let m = Material::default();
    assert_eq!(lit[0], (200.0 * (m.ambient + m.diffuse)).min(255.0) as u8);
    assert_eq!(dark[0], (200.0 * m.ambient) as u8);
}

#[test]
fn scaled_items_and_buffer_reuse() {
    let mut scene = Scene::new();
    // A unit cube scaled into a 0.6 m cube renders like `cube(0.3)`.
    scene.add_scaled(cube(0.5), at(2.0, 0.0, 0.0), Vector3::repeat(0.6), Material::solid(RED));
    let mut r = Renderer::new();
    let (_, _, n) = centroid(r.render(&scene, &Isometry3::identity(), &pinhole()), W, is_red);
    assert!((100..=150).contains(&n), "{n}");
    let big = CameraIntrinsics::pinhole(2 * W, 2 * H, 90.0);
    let img = r.render(&scene, &Isometry3::identity(), &big);
    assert_eq!(img.len(), (4 * W * H * 3) as usize);
    let (_, _, n4) = centroid(img, 2 * W, is_red);
    assert!((3.2..4.4).contains(&(n4 as f32 / n as f32)), "{n4} vs 4 x {n}");
    scene.items[0].visible = false;
    let img = r.render(&scene, &Isometry3::identity(), &pinhole());
    assert!(img.chunks_exact(3).all(|c| c == scene.background));
}

#[test]
fn primitives_render_as_expected_silhouettes() {
    // Sphere of radius 0.3 at 2 m: disc radius about 0.3 / 2 * 32 = 4.8 px -> ~72 px area.
    let mut r = Renderer::new();
    let mut scene = Scene::new();
    scene.add(Arc::new(Mesh::sphere(0.3, 24)), at(2.0, 0.0, 0.0), Material::solid(RED));
    let (_, _, n) = centroid(r.render(&scene, &Isometry3::identity(), &pinhole()), W, is_red);
    assert!((55..=90).contains(&n), "sphere {n}");
    // A cylinder seen side-on, axis z: a 0.6 x 0.8 m rectangle (front at x = 1.7 .. 2).
    let mut scene = Scene::new();
    scene.add(Arc::new(Mesh::cylinder(0.3, 0.4, 24)), at(2.0, 0.0, 0.0), Material::solid(RED));
    let (cx, cy, n) = centroid(r.render(&scene, &Isometry3::identity(), &pinhole()), W, is_red);
    assert!((130..=220).contains(&n) && (cx - 32.0).abs() < 0.6 && (cy - 24.0).abs() < 0.6, "cylinder {n}");
}

#[test]
fn png_round_trip() {
    let mut scene = Scene::new();
    scene.add(cube(0.3), at(2.0, 0.0, 0.0), Material::solid(RED));
    let mut r = Renderer::new();
    let img = r.render(&scene, &Isometry3::identity(), &pinhole()).to_vec();
    let path = std::env::temp_dir().join(format!("falcon_render_test_{}.png", std::process::id()));
    write_png(&path, W, H, &img).unwrap();
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (W, H));
    assert_eq!(&buf[..info.buffer_size()], &img[..]);
    std::fs::remove_file(&path).ok();
    assert!(write_png(&path, W, H, &img[3..]).is_err());
}

/// A ~1500-triangle room scene for timing.
pub(crate) fn bench_scene() -> Scene {
    let mut scene = Scene::new();
    let room = Arc::new(Mesh::cuboid(Vector3::new(3.0, 3.0, 1.5)).inverted());
    scene.add(
        room,
        at(0.0, 0.0, 1.5),
        Material::new(Texture::Noise { a: [200, 190, 170], b: [150, 140, 120], scale: 0.4 }),
    );
    let floor = Arc::new(Mesh::plane(3.0, 3.0));
    scene.add(
        floor,
        at(0.0, 0.0, 0.01),
        Material::new(Texture::Checker { a: [90, 90, 90], b: [200, 200, 200], cell: 0.3 }),
    );
    let table = Arc::new(Mesh::cuboid(Vector3::new(0.5, 0.4, 0.02)));
    let leg = Arc::new(Mesh::cylinder(0.03, 0.35, 12));
    let ball = Arc::new(Mesh::sphere(0.06, 16));
    let block = cube(0.04);
    let wood = Material::new(Texture::Wood { a: [160, 110, 60], b: [110, 70, 35], scale: 0.05 });
    scene.add(table, at(1.2, 0.0, 0.72), wood.clone());
    for (x, y) in [(0.75, 0.35), (0.75, -0.35), (1.65, 0.35), (1.65, -0.35)] {
        scene.add(leg.clone(), at(x, y, 0.35), wood.clone());
    }
    for k in 0..5 {
        let y = -0.3 + 0.15 * k as f32;
        scene.add(ball.clone(), at(1.0, y, 0.8), Material::solid([200, 40 * k as u8, 40]));
        scene.add(
            block.clone(),
            at(1.3, y, 0.78),
            Material::new(Texture::Stripes { a: RED, b: BLUE, width: 0.02, axis: 2 }),
        );
    }
    let arm = Arc::new(Mesh::cylinder(0.04, 0.2, 16));
    for k in 0..4 {
        scene.add(arm.clone(), at(0.2 + 0.1 * k as f32, -0.1, 0.5 + 0.1 * k as f32), Material::solid([60, 60, 70]));
    }
    scene
}

/// Run with: cargo test --release -p falcon-sim render::tests::bench_frame_time -- --ignored --nocapture
#[test]
#[ignore]
fn bench_frame_time() {
    let scene = bench_scene();
    println!("scene: {} triangles", scene.triangle_count());
    let cam =
        Isometry3::from_parts(Translation3::new(-0.3, 0.1, 1.0), UnitQuaternion::from_euler_angles(0.0, 0.35, -0.05));
    let mut r = Renderer::new();
    for intr in [
        CameraIntrinsics::pinhole(96, 96, 90.0),
        CameraIntrinsics::pinhole(224, 224, 90.0),
        CameraIntrinsics::fisheye(96, 96, 180.0),
        CameraIntrinsics::fisheye(224, 224, 180.0),
    ] {
        let frames = 2000;
        r.render(&scene, &cam, &intr);
        let t0 = std::time::Instant::now();
        let cpu0 = thread_cpu_ns();
        let mut sum = 0u64;
        for i in 0..frames {
            let c = cam * Isometry3::translation(0.0, 0.0, 0.0001 * i as f32);
            sum += r.render(&scene, &c, &intr)[0] as u64;
        }
        let wall = t0.elapsed().as_secs_f64() / frames as f64;
        let cpu = thread_cpu_ns().zip(cpu0).map(|(b, a)| (b - a) as f64 * 1e-9 / frames as f64);
        println!(
            "{:?} {}x{}: {:.1} us/frame wall, {:.1} us/frame thread CPU time ({sum})",
            intr.projection,
            intr.width,
            intr.height,
            wall * 1e6,
            cpu.unwrap_or(f64::NAN) * 1e6
        );
        if let Ok(dir) = std::env::var("FALCON_RENDER_PNG_DIR") {
            let name = format!(
                "{}/bench_{}_{}.png",
                dir,
                if matches!(intr.projection, Projection::Fisheye { .. }) { "fisheye" } else { "pinhole" },
                intr.width
            );
            write_png(std::path::Path::new(&name), intr.width, intr.height, r.image()).unwrap();
        }
    }
}

/// Nanoseconds this thread has run on a CPU (Linux schedstat), unaffected by waiting for a core.
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat").ok()?.split_whitespace().next()?.parse().ok()
}

/// FNV-1a, to pin whole images in a few digits.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

#[test]
fn images_of_a_fixed_scene_are_pinned() {
    // Trained policies consume these images: a renderer change that alters any pixel must be a
    // deliberate one (update the hashes and say why). `render::golden` measures such changes.
    let scene = bench_scene();
    let cam =
        Isometry3::from_parts(Translation3::new(-0.3, 0.1, 1.0), UnitQuaternion::from_euler_angles(0.0, 0.35, -0.05));
    let cameras = [
        CameraIntrinsics::pinhole(96, 96, 90.0),
        CameraIntrinsics::pinhole(96, 96, 85.0),
        CameraIntrinsics::fisheye(96, 96, 170.0),
        CameraIntrinsics::fisheye(64, 48, 200.0),
    ];
    let mut r = Renderer::new();
    let hashes: Vec<u64> = cameras.iter().map(|intr| fnv1a(r.render(&scene, &cam, intr))).collect();
    assert_eq!(
        hashes,
        [0xe7734a3366385f29, 0xd492dbe2275d344e, 0x06cd332b9b51e497, 0xf9c5958a7fd0c52e],
        "{hashes:#018x?}"
    );
}
