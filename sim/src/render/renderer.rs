//! The frame pipeline: cull items, transform vertices, cull/clip triangles, project, rasterize.

use super::camera::{CameraIntrinsics, CameraModel};
use super::cone::fisheye_reach;
use super::fisheye::FisheyeRefiner;
use super::raster::{ClipVert, Plane, Poly, ScreenVert, Target, N_ATTR, PAD};
use super::scene::{Scene, SceneItem};
use super::texture::{Lattice, Shader};
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

/// Fisheye triangles are split until their projected edges are at most this long (pixels), or
/// `fisheye::FISHEYE_MAX_LEVEL` halvings deep.
const FISHEYE_MIN_EDGE_PX: f32 = 4.0;
const FISHEYE_MAX_EDGE_PX: f32 = 32.0;
/// Texture lookups happen this far (metres) inside the surface, so faces lying exactly on a
/// pattern boundary (a floor at z = 0 under a checker) do not flicker between the two colours.
const TEXTURE_INSET: f32 = 1e-3;
/// Pinhole triangles are clipped to a guard band this many times wider than the view, which
/// keeps projected coordinates small; the bounding box handles the rest.
const GUARD_BAND: f32 = 2.0;
/// Item id of pixels no surface covers.
const NO_ITEM: u32 = u32::MAX;

/// Software rasterizer owning its frame buffers; reuse one per camera to avoid allocation.
pub struct Renderer {
    /// Near clipping distance, metres: along the view axis for the pinhole, from the camera for
    /// the fisheye.
    pub near: f32,
    color: Vec<u8>,
    depth: Vec<f32>,
    attr: Vec<[f32; N_ATTR]>,
    item: Vec<u32>,
    width: usize,
    height: usize,
    verts: Vec<ClipVert>,
    order: Vec<(f32, u32)>,
    shaders: Vec<Shader>,
    fisheye: FisheyeRefiner,
    /// Items of the last frame skipped whole as hidden (fisheye only).
    skipped: usize,
}

impl Default for Renderer {
    fn default() -> Self {
        Renderer::new()
    }
}

/// Per-frame constants shared by all triangles.
struct Frame {
    cam: CameraModel,
    /// Clip planes: near first, then (pinhole) the four guard-band planes.
    clip: [Plane; 5],
    n_clip: usize,
    /// Tight view planes (pinhole sides), for the cheap all-outside rejection.
    view: [Plane; 5],
    n_view: usize,
    fisheye_edge2: f32,
}

impl Renderer {
    pub fn new() -> Renderer {
        Renderer {
            near: 0.01,
            color: Vec::new(),
            depth: Vec::new(),
            attr: Vec::new(),
            item: Vec::new(),
            width: 0,
            height: 0,
            verts: Vec::new(),
            order: Vec::new(),
            shaders: Vec::new(),
            fisheye: FisheyeRefiner::default(),
            skipped: 0,
        }
    }

    /// Renders `scene` seen from `camera_to_world` (camera looks along +x, +y left, +z up) and
    /// returns the RGB8 image, row-major, top row first, `width * height * 3` bytes.
    pub fn render(&mut self, scene: &Scene, camera_to_world: &Isometry3<f32>, intr: &CameraIntrinsics) -> &[u8] {
        let (w, h) = (intr.width as usize, intr.height as usize);
        self.width = w;
        self.height = h;
        self.color.resize(w * h * 3, 0);
        self.depth.resize(w * h + PAD, 0.0);
        self.attr.resize(w * h + PAD, [0.0; N_ATTR]);
        self.item.resize(w * h + PAD, NO_ITEM);
        self.depth.fill(0.0);
        self.item.fill(NO_ITEM);
        if w == 0 || h == 0 {
            return &self.color;
        }

        let frame = self.frame(intr);
        let world_to_cam = camera_to_world.inverse();
        let light = scene.light_dir.try_normalize(1e-12).unwrap_or_else(Vector3::z);

        // Visible items, nearest first, so most hidden pixels fail the depth test before shading.
        self.order.clear();
        for (i, item) in scene.items.iter().enumerate() {
            if let Some(dist) = item_in_view(item, &world_to_cam, &frame) {
                self.order.push((dist, i as u32));
            }
        }
        self.order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        self.skipped = 0;

        let mut target =
            Target { depth: &mut self.depth, attr: &mut self.attr, item: &mut self.item, width: w, height: h };
        for &(_, i) in &self.order {
            let item = &scene.items[i as usize];
            transform_vertices(item, &world_to_cam, &light, &mut self.verts);
            if frame.cam.fisheye && hidden_under_fisheye(&target, &frame.cam, item, &world_to_cam, &self.verts) {
                self.skipped += 1;
                continue;
            }
            draw_item(&mut target, &mut self.fisheye, &frame, item, i, &self.verts);
        }

        // Shade each pixel once, from its nearest surface.
        self.shaders.clear();
        self.shaders.extend(scene.items.iter().map(|item| item.material.shader()));
        let mut lattice = Lattice::default();
        for ((px, &id), at) in self.color.chunks_exact_mut(3).zip(&self.item).zip(&self.attr) {
            let c = match self.shaders.get(id as usize) {
                Some(shader) => shader.shade([at[0], at[1], at[2]], at[3], &mut lattice),
                None => scene.background,
            };
            px.copy_from_slice(&c);
        }
        &self.color
    }

    /// The last rendered image (same as `render`'s return value).
    pub fn image(&self) -> &[u8] {
        &self.color
    }

    /// Inverse depth of the last frame per pixel, 0 where nothing was drawn: 1 / (distance along
    /// the view axis) for the pinhole, 1 / (distance from the camera) for the fisheye.
    pub fn inverse_depth(&self) -> &[f32] {
        &self.depth[..self.width * self.height]
    }

    /// How many items of the last frame were skipped whole, found hidden before drawing (the
    /// fisheye only; the image is the same as with them drawn).
    pub fn items_skipped(&self) -> usize {
        self.skipped
    }

    pub fn size(&self) -> (u32, u32) {
        (self.width as u32, self.height as u32)
    }

    fn frame(&self, intr: &CameraIntrinsics) -> Frame {
        let cam = CameraModel::new(intr);
        // Pinhole: `near` along the view axis. Fisheye: keep everything at least `near` away up to
        // the widest angle the image sees (at most 89.5 degrees; the camera plane bounds the view).
        let near_x = if cam.fisheye { self.near * cam.max_theta.min(89.5f32.to_radians()).cos() } else { self.near };
        let near = Plane { n: [1.0, 0.0, 0.0], d: -near_x };
        let sides = |gx: f32, gy: f32| {
            [
                near,
                Plane { n: [gx, -1.0, 0.0], d: 0.0 }, // y <= gx * x (left edge)
                Plane { n: [gx, 1.0, 0.0], d: 0.0 },  // right edge
                Plane { n: [gy, 0.0, -1.0], d: 0.0 }, // top edge
                Plane { n: [gy, 0.0, 1.0], d: 0.0 },  // bottom edge
            ]
        };
        let edge = (2.0 * cam.f).sqrt().clamp(FISHEYE_MIN_EDGE_PX, FISHEYE_MAX_EDGE_PX);
        if cam.fisheye {
            Frame { cam, clip: [near; 5], n_clip: 1, view: [near; 5], n_view: 1, fisheye_edge2: edge * edge }
        } else {
            Frame {
                cam,
                clip: sides(GUARD_BAND * cam.tan_x, GUARD_BAND * cam.tan_y),
                n_clip: 5,
                view: sides(cam.tan_x, cam.tan_y),
                n_view: 5,
                fisheye_edge2: 0.0,
            }
        }
    }
}

/// Bounding-sphere test; returns the distance of the item's centre from the camera if any part of
/// it may be visible.
fn item_in_view(item: &SceneItem, world_to_cam: &Isometry3<f32>, frame: &Frame) -> Option<f32> {
    if !item.visible || item.mesh.indices.is_empty() {
        return None;
    }
    let (c, r) = item.mesh.bounds();
    let s = item.scale;
    let r = r * s.abs().max();
    let c = world_to_cam * (item.pose * Point3::from(c.coords.component_mul(&s)));
    if frame.clip[0].dist(&[c.x, c.y, c.z]) < -r {
        return None;
    }
    let dist = c.coords.norm();
    let cam = &frame.cam;
    if cam.fisheye {
        if dist > r {
            let theta = (c.y * c.y + c.z * c.z).sqrt().atan2(c.x);
            if theta - (r / dist).asin() > cam.max_theta {
                return None;
            }
        }
    } else {
        let planes = [(cam.tan_x, c.y), (cam.tan_x, -c.y), (cam.tan_y, c.z), (cam.tan_y, -c.z)];
        for (t, off) in planes {
            // Side plane through the origin with inward normal (t, -1) / sqrt(t^2 + 1).
            if (t * c.x - off) < -r * (t * t + 1.0).sqrt() {
                return None;
            }
        }
    }
    Some(dist)
}

/// Whether nothing of an item (its camera-space vertices `verts`) can show in the fisheye image: it
/// lies outside it, or everything it could cover already holds a nearer surface. Items are drawn
/// nearest first, so those behind the cabinet front or the robot's near side are skipped whole.
fn hidden_under_fisheye(
    target: &Target,
    cam: &CameraModel,
    item: &SceneItem,
    world_to_cam: &Isometry3<f32>,
    verts: &[ClipVert],
) -> bool {
    let Some(reach) = fisheye_reach(cam, verts.iter().map(|v| v.p), target.width, target.height) else {
        return false;
    };
    match reach.pixels {
        None => true,
        Some(pixels) => {
            // The nearest point of the item's box is a much tighter bound than the cone's for items
            // just behind another (a drawer's sides behind its front).
            let nearest = reach.within(distance_to_box(item, world_to_cam)).nearest;
            target.hidden(pixels, nearest, HIDDEN_ITEM_MAX_PIXELS)
        }
    }
}

/// Distance from the camera to the item's (scaled, posed) bounding box; 0 if the camera is inside it.
fn distance_to_box(item: &SceneItem, world_to_cam: &Isometry3<f32>) -> f32 {
    let to_cam = world_to_cam * item.pose;
    // The camera in the item's frame, where vertices sit at their scaled positions.
    let camera = to_cam.inverse_transform_point(&Point3::origin()).coords;
    let (lo, hi) = item.mesh.bounding_box();
    let (a, b) = (lo.component_mul(&item.scale), hi.component_mul(&item.scale));
    let gap = Vector3::from_fn(|k, _| {
        let (lo, hi) = (a[k].min(b[k]), a[k].max(b[k]));
        camera[k] - camera[k].clamp(lo, hi)
    });
    gap.norm()
}

/// Items whose bounding box covers more pixels are drawn without the test.
const HIDDEN_ITEM_MAX_PIXELS: usize = 4096;

/// Fills `out` with the item's vertices in camera space, with the scaled local position and the
/// light cosine as attributes.
fn transform_vertices(item: &SceneItem, world_to_cam: &Isometry3<f32>, light: &Vector3<f32>, out: &mut Vec<ClipVert>) {
    let to_cam = world_to_cam * item.pose;
    let rot: Matrix3<f32> = to_cam.rotation.to_rotation_matrix().into_inner();
    let t = to_cam.translation.vector;
    let s = item.scale;
    let inv_s = s.map(|v| if v != 0.0 { 1.0 / v } else { 0.0 });
    let light_local = item.pose.rotation.inverse() * light;
    let uniform = s.x == s.y && s.y == s.z;
    let mesh = &item.mesh;
    out.clear();
    out.extend(mesh.positions.iter().zip(&mesh.normals).map(|(p, n)| {
        let ps = p.coords.component_mul(&s);
        let pc = rot * ps + t;
        let ndl = if uniform {
            n.dot(&light_local) * s.x.signum()
        } else {
            let ns = n.component_mul(&inv_s);
            ns.dot(&light_local) / ns.norm().max(1e-12)
        };
        ClipVert { p: [pc.x, pc.y, pc.z], a: [ps.x, ps.y, ps.z, ndl] }
    }));
}

fn draw_item(
    target: &mut Target,
    fisheye: &mut FisheyeRefiner,
    frame: &Frame,
    item: &SceneItem,
    id: u32,
    verts: &[ClipVert],
) {
    let mesh = &item.mesh;
    let mirrored = item.scale.x * item.scale.y * item.scale.z < 0.0;
    for tri in &mesh.indices {
        let mut v = tri.map(|i| verts[i as usize]);
        // Cheap rejection: all three corners outside one view plane.
        if frame.view[..frame.n_view].iter().any(|pl| v.iter().all(|c| pl.dist(&c.p) < 0.0)) {
            continue;
        }
        // Facing: the camera is at the origin, so front faces have normals against the view ray.
        let (p0, p1, p2) = (vec3(v[0].p), vec3(v[1].p), vec3(v[2].p));
        let facing = (p1 - p0).cross(&(p2 - p0)).dot(&p0);
        let front = (facing < 0.0) != mirrored;
        if !front {
            if mesh.closed {
                continue;
            }
            for c in &mut v {
                c.a[3] = -c.a[3]; // lit from the side we see
            }
        }
        inset_texture_coords(&mut v);

        let needs_clip: [bool; 5] =
            std::array::from_fn(|k| k < frame.n_clip && v.iter().any(|c| frame.clip[k].dist(&c.p) < 0.0));
        if needs_clip.iter().any(|&b| b) {
            let mut poly = Poly::triangle(v[0], v[1], v[2]);
            for (k, _) in needs_clip.iter().enumerate().filter(|(_, &b)| b) {
                poly = poly.clip(&frame.clip[k]);
                if poly.n < 3 {
                    break;
                }
            }
            for i in 1..poly.n.saturating_sub(1) {
                emit(target, fisheye, frame, id, [&poly.v[0], &poly.v[i], &poly.v[i + 1]]);
            }
        } else {
            emit(target, fisheye, frame, id, [&v[0], &v[1], &v[2]]);
        }
    }
}

#[inline]
fn vec3(p: [f32; 3]) -> Vector3<f32> {
    Vector3::new(p[0], p[1], p[2])
}

/// Moves the texture lookup points of a triangle slightly against its local geometric normal.
#[inline]
fn inset_texture_coords(v: &mut [ClipVert; 3]) {
    let q = |c: &ClipVert| Vector3::new(c.a[0], c.a[1], c.a[2]);
    let n = (q(&v[1]) - q(&v[0])).cross(&(q(&v[2]) - q(&v[0])));
    if let Some(n) = n.try_normalize(1e-20) {
        for c in v.iter_mut() {
            for k in 0..3 {
                c.a[k] -= n[k] * TEXTURE_INSET;
            }
        }
    }
}

/// Projects and rasterizes a triangle already inside the clip volume.
fn emit(target: &mut Target, fisheye: &mut FisheyeRefiner, frame: &Frame, id: u32, v: [&ClipVert; 3]) {
    if frame.cam.fisheye {
        fisheye.triangle(target, &frame.cam, frame.fisheye_edge2, id, v);
    } else {
        let s = v.map(|v| ScreenVert::new(frame.cam.project(v.p), &v.a));
        target.triangle(s, id);
    }
}
