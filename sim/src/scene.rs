//! Builds the renderer's scene from the world and renders the tri-camera rig (paper Sec. IV-B): wrist and
//! head are pinhole cameras, the body camera is a wide fisheye that sees the arm and what is ahead.

use std::sync::Arc;

use nalgebra::Vector3;

use falcon_common::msg::{Camera, CameraFrame};

use crate::geom::{Iso, Obb};
use crate::render::{CameraIntrinsics, Material, Mesh, Renderer, Scene, Texture};
use crate::sim::SimWorld;
use crate::world::{cabinet, toy, ROOM_HALF, WALL_HEIGHT};
use falcon_robot::model::Geometry;

/// Intrinsics of each camera at a given square resolution.
pub fn intrinsics(camera: Camera, side: u32) -> CameraIntrinsics {
    match camera {
        Camera::Wrist => CameraIntrinsics::pinhole(side, side, 90.0),
        Camera::Head => CameraIntrinsics::pinhole(side, side, 85.0),
        Camera::Body => CameraIntrinsics::fisheye(side, side, 170.0),
    }
}

/// The link the camera is mounted on (the robot model's camera mounts).
pub fn frame_name(camera: Camera) -> &'static str {
    falcon_robot::camera_link(camera)
}

/// The world as renderable items; moving parts are re-posed each frame, meshes are built once.
pub struct WorldScene {
    scene: Scene,
    cube: Arc<Mesh>,
    /// Scene indices of drawer panels (3 drawers x 5 panels + handle), the toy, and robot visuals.
    drawers: Vec<usize>,
    toy: usize,
    robot: Vec<usize>,
    renderer: Renderer,
}

fn rgb(c: [f32; 4]) -> [u8; 3] {
    [(c[0] * 255.0) as u8, (c[1] * 255.0) as u8, (c[2] * 255.0) as u8]
}

impl WorldScene {
    pub fn new(world: &SimWorld) -> Self {
        let mut scene = Scene::new();
        let cube = Arc::new(Mesh::cuboid(Vector3::new(0.5, 0.5, 0.5)));
        let add_box = |scene: &mut Scene, obb: &Obb, material: Material| {
            scene.add_scaled(cube.clone(), obb.pose, obb.half * 2.0, material)
        };
        // Room: checker floor, textured walls (vision needs cues).
        let floor = Material::new(Texture::Checker { a: [150, 140, 120], b: [95, 90, 80], cell: 0.25 });
        add_box(&mut scene, &Obb::aabb([-ROOM_HALF, -ROOM_HALF, -0.02], [ROOM_HALF, ROOM_HALF, 0.0]), floor);
        let wall = |a, b| Material::new(Texture::Stripes { a, b, width: 0.3, axis: 2 });
        let walls = [
            (
                [ROOM_HALF, -ROOM_HALF, 0.0],
                [ROOM_HALF + 0.05, ROOM_HALF, WALL_HEIGHT],
                wall([190, 200, 210], [160, 175, 190]),
            ),
            (
                [-ROOM_HALF - 0.05, -ROOM_HALF, 0.0],
                [-ROOM_HALF, ROOM_HALF, WALL_HEIGHT],
                wall([200, 190, 170], [180, 165, 140]),
            ),
            (
                [-ROOM_HALF, ROOM_HALF, 0.0],
                [ROOM_HALF, ROOM_HALF + 0.05, WALL_HEIGHT],
                Material::new(Texture::Noise { a: [170, 200, 170], b: [120, 160, 120], scale: 0.4 }),
            ),
            (
                [-ROOM_HALF, -ROOM_HALF - 0.05, 0.0],
                [ROOM_HALF, -ROOM_HALF, WALL_HEIGHT],
                Material::new(Texture::Noise { a: [200, 170, 170], b: [160, 120, 120], scale: 0.4 }),
            ),
        ];
        for (min, max, m) in walls {
            add_box(&mut scene, &Obb::aabb(min, max), m);
        }
        let wood = Material::new(Texture::Wood { a: [150, 100, 60], b: [110, 70, 40], scale: 0.05 });
        for b in world.cabinet.carcass() {
            add_box(&mut scene, &b, wood.clone());
        }
        let front = Material::new(Texture::Wood { a: [205, 170, 120], b: [170, 135, 90], scale: 0.04 });
        let mut drawers = Vec::new();
        for d in &world.cabinet.drawers {
            for p in d.panels() {
                drawers.push(add_box(&mut scene, &p, front.clone()));
            }
            drawers.push(add_box(&mut scene, &d.handle_box(), Material::solid([60, 60, 70])));
        }
        let t = toy::HALF_SIZE;
        let toy_box = Obb::new(
            Iso::translation(world.toy.position.x, world.toy.position.y, world.toy.position.z),
            Vector3::new(t, t, t),
        );
        let toy = add_box(&mut scene, &toy_box, Material::solid([220, 40, 40]));
        let mut robot = Vec::new();
        for v in world.robot().link_visuals() {
            let (mesh, scale) = match v.geometry {
                Geometry::Box { size } => (cube.clone(), Vector3::new(size[0], size[1], size[2])),
                Geometry::Cylinder { radius, length } => {
                    (Arc::new(Mesh::cylinder(radius, length / 2.0, 12)), Vector3::new(1.0, 1.0, 1.0))
                }
                Geometry::Sphere { radius } => (Arc::new(Mesh::sphere(radius, 8)), Vector3::new(1.0, 1.0, 1.0)),
            };
            robot.push(scene.add_scaled(mesh, Iso::identity(), scale, Material::solid(rgb(v.rgba))));
        }
        let _ = cabinet::FRONT_X;
        let mut s = Self { scene, cube, drawers, toy, robot, renderer: Renderer::new() };
        s.update(world);
        s
    }

    /// Re-poses the moving parts: drawers, toy, robot links.
    pub fn update(&mut self, world: &SimWorld) {
        let mut i = 0;
        for d in &world.cabinet.drawers {
            for p in d.panels().iter().chain(std::iter::once(&d.handle_box())) {
                self.scene.set_pose(self.drawers[i], p.pose);
                i += 1;
            }
        }
        let p = world.toy.position;
        let toy_pose = Iso::new(p.coords, Vector3::z() * world.toy.yaw);
        self.scene.set_pose(self.toy, toy_pose);
        for ((idx, pose), v) in self.robot.iter().zip(world.link_poses()).zip(world.robot().link_visuals()) {
            self.scene.set_pose(*idx, pose * v.origin);
        }
        let _ = &self.cube;
    }

    /// Renders one camera of the rig at `side` x `side` pixels.
    pub fn render(&mut self, world: &SimWorld, camera: Camera, side: u32, seq: u64, stamp_ns: u64) -> CameraFrame {
        let pose = world.frame(frame_name(camera)).unwrap_or_else(Iso::identity);
        let rgb8 = self.renderer.render(&self.scene, &pose, &intrinsics(camera, side)).to_vec();
        CameraFrame { camera, seq, stamp_ns, width: side, height: side, rgb8 }
    }
}
