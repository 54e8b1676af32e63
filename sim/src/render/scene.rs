//! Scene description: posed, scaled, textured meshes and a directional light.

use super::mesh::Mesh;
use super::texture::Material;
use nalgebra::{Isometry3, Vector3};
use std::sync::Arc;

/// One mesh instance. Rendering uses `pose * diag(scale) * p` for mesh points `p`.
#[derive(Debug, Clone)]
pub struct SceneItem {
    pub mesh: Arc<Mesh>,
    /// Object-to-world.
    pub pose: Isometry3<f32>,
    /// Per-axis scale applied in object space before `pose` (textures use the scaled point).
    pub scale: Vector3<f32>,
    pub material: Material,
    /// Hidden items are skipped.
    pub visible: bool,
}

impl SceneItem {
    pub fn new(mesh: Arc<Mesh>, pose: Isometry3<f32>, material: Material) -> SceneItem {
        SceneItem { mesh, pose, scale: Vector3::repeat(1.0), material, visible: true }
    }
}

/// Everything the renderer draws. Cheap to update in place each frame: meshes are shared.
#[derive(Debug, Clone)]
pub struct Scene {
    pub items: Vec<SceneItem>,
    /// Direction towards the light, in the world frame (need not be normalized).
    pub light_dir: Vector3<f32>,
    /// Colour of pixels no surface covers.
    pub background: [u8; 3],
}

impl Default for Scene {
    fn default() -> Self {
        Scene { items: Vec::new(), light_dir: Vector3::new(0.3, 0.2, 1.0), background: [135, 170, 210] }
    }
}

impl Scene {
    pub fn new() -> Scene {
        Scene::default()
    }

    /// Adds an unscaled item; returns its index into `items`.
    pub fn add(&mut self, mesh: Arc<Mesh>, pose: Isometry3<f32>, material: Material) -> usize {
        self.add_item(SceneItem::new(mesh, pose, material))
    }

    /// Adds an item with a per-axis scale; returns its index into `items`.
    pub fn add_scaled(
        &mut self,
        mesh: Arc<Mesh>,
        pose: Isometry3<f32>,
        scale: Vector3<f32>,
        material: Material,
    ) -> usize {
        self.add_item(SceneItem { scale, ..SceneItem::new(mesh, pose, material) })
    }

    pub fn add_item(&mut self, item: SceneItem) -> usize {
        self.items.push(item);
        self.items.len() - 1
    }

    /// Moves item `index` (panics if out of range).
    pub fn set_pose(&mut self, index: usize, pose: Isometry3<f32>) {
        self.items[index].pose = pose;
    }

    pub fn triangle_count(&self) -> usize {
        self.items.iter().filter(|i| i.visible).map(|i| i.mesh.triangle_count()).sum()
    }
}
