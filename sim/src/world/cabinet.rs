//! The cabinet: a 0.40 x 0.60 x 0.50 m carcass whose front face is the plane x = FRONT_X, with three drawers
//! stacked on prismatic rails that open towards -x from 0 to 0.30 m, each with a handle bar.

use nalgebra::{Point3, Vector3};

use crate::geom::Obb;

pub const FRONT_X: f32 = 2.0;
pub const DEPTH: f32 = 0.40;
pub const HALF_WIDTH: f32 = 0.30;
pub const HEIGHT: f32 = 0.50;
pub const PANEL: f32 = 0.015;
pub const MAX_OPENING: f32 = 0.30;
/// Interior depth of a drawer box (front panel to back panel).
pub const DRAWER_DEPTH: f32 = 0.34;
/// How far the handle bar stands out of the drawer front, and its half width along y.
pub const HANDLE_OUT: f32 = 0.035;
pub const HANDLE_HALF_WIDTH: f32 = 0.06;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum DrawerId {
    Bottom,
    Middle,
    Top,
}

/// One drawer: vertical extent of its front panel and how far it is open.
#[derive(Debug, Clone, Copy)]
pub struct Drawer {
    pub id: DrawerId,
    pub z_min: f32,
    pub z_max: f32,
    /// 0 (closed) ..= MAX_OPENING.
    pub opening: f32,
}

impl Drawer {
    /// x of the drawer's front face.
    pub fn front_x(&self) -> f32 {
        FRONT_X - self.opening
    }

    /// Centre of the handle bar's grasp point.
    pub fn handle(&self) -> Point3<f32> {
        Point3::new(self.front_x() - HANDLE_OUT, 0.0, (self.z_min + self.z_max) / 2.0)
    }

    /// The point of the handle bar's grasp line nearest `p`: fingers closing anywhere along the 12 cm bar
    /// (a finger's width inside its ends) hold it, not only at its centre.
    pub fn handle_nearest(&self, p: &Point3<f32>) -> Point3<f32> {
        let h = self.handle();
        let reach = HANDLE_HALF_WIDTH - 0.01;
        Point3::new(h.x, p.y.clamp(h.y - reach, h.y + reach), h.z)
    }

    /// Box of the drawer's interior (where a placed toy rests), moving with the drawer.
    pub fn interior(&self) -> Obb {
        let x0 = self.front_x() + PANEL;
        Obb::aabb(
            [x0, -HALF_WIDTH + 2.0 * PANEL, self.z_min + PANEL],
            [x0 + DRAWER_DEPTH - 2.0 * PANEL, HALF_WIDTH - 2.0 * PANEL, self.z_max - PANEL],
        )
    }

    /// Height of the drawer's floor, where an object dropped into it comes to rest.
    pub fn floor_z(&self) -> f32 {
        self.z_min + PANEL
    }

    /// The drawer's solid parts: front, bottom, two sides, back (it is open on top).
    pub fn panels(&self) -> [Obb; 5] {
        let f = self.front_x();
        let (y0, y1) = (-HALF_WIDTH + PANEL, HALF_WIDTH - PANEL);
        let (z0, z1) = (self.z_min, self.z_max);
        let back = f + DRAWER_DEPTH;
        let inner_top = z1 - 0.03; // sides and back are lower than the front panel
        [
            Obb::aabb([f, y0, z0], [f + PANEL, y1, z1]),
            Obb::aabb([f, y0, z0], [back, y1, z0 + PANEL]),
            Obb::aabb([f, y0, z0], [back, y0 + PANEL, inner_top]),
            Obb::aabb([f, y1 - PANEL, z0], [back, y1, inner_top]),
            Obb::aabb([back - PANEL, y0, z0], [back, y1, inner_top]),
        ]
    }

    pub fn handle_box(&self) -> Obb {
        let h = self.handle();
        Obb::new(
            crate::geom::Iso::translation(h.x + 0.005, h.y, h.z),
            Vector3::new(HANDLE_OUT / 2.0 + 0.005, HANDLE_HALF_WIDTH, 0.008),
        )
    }
}

#[derive(Debug, Clone)]
pub struct Cabinet {
    pub drawers: [Drawer; 3],
}

impl Cabinet {
    pub fn new(top_opening: f32) -> Self {
        Self {
            drawers: [
                Drawer { id: DrawerId::Bottom, z_min: 0.02, z_max: 0.16, opening: 0.0 },
                Drawer { id: DrawerId::Middle, z_min: 0.18, z_max: 0.32, opening: 0.0 },
                Drawer { id: DrawerId::Top, z_min: 0.34, z_max: 0.48, opening: top_opening.clamp(0.0, MAX_OPENING) },
            ],
        }
    }

    pub fn top(&self) -> &Drawer {
        &self.drawers[2]
    }

    pub fn top_mut(&mut self) -> &mut Drawer {
        &mut self.drawers[2]
    }

    /// The carcass (top, sides, back, bottom): fixed parts of the cabinet.
    pub fn carcass(&self) -> [Obb; 5] {
        let (x0, x1) = (FRONT_X, FRONT_X + DEPTH);
        [
            Obb::aabb([x0, -HALF_WIDTH, HEIGHT - PANEL], [x1, HALF_WIDTH, HEIGHT]),
            Obb::aabb([x0, -HALF_WIDTH, 0.0], [x1, -HALF_WIDTH + PANEL, HEIGHT]),
            Obb::aabb([x0, HALF_WIDTH - PANEL, 0.0], [x1, HALF_WIDTH, HEIGHT]),
            Obb::aabb([x1 - PANEL, -HALF_WIDTH, 0.0], [x1, HALF_WIDTH, HEIGHT]),
            Obb::aabb([x0, -HALF_WIDTH, 0.0], [x1, HALF_WIDTH, PANEL]),
        ]
    }

    /// The whole cabinet as one box (for the body-collision check and the navigation picture).
    pub fn footprint(&self) -> Obb {
        Obb::aabb([FRONT_X, -HALF_WIDTH, 0.0], [FRONT_X + DEPTH, HALF_WIDTH, HEIGHT])
    }

    /// Height of the cabinet top surface.
    pub fn top_z(&self) -> f32 {
        HEIGHT
    }

    /// Whether a point is over the cabinet top (for where a released object lands).
    pub fn over_top(&self, p: &Point3<f32>) -> bool {
        p.x >= FRONT_X && p.x <= FRONT_X + DEPTH && p.y.abs() <= HALF_WIDTH
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_handle_is_held_along_its_bar_not_only_at_its_centre() {
        let d = *Cabinet::new(0.1).top();
        let h = d.handle();
        let along = Point3::new(h.x, h.y - 0.04, h.z);
        assert_eq!(d.handle_nearest(&along), along, "4 cm along the 12 cm bar is on it");
        let past_end = Point3::new(h.x + 0.01, h.y + 0.09, h.z + 0.02);
        let n = d.handle_nearest(&past_end);
        assert_eq!((n.x, n.y, n.z), (h.x, h.y + HANDLE_HALF_WIDTH - 0.01, h.z), "clamped inside the bar's end");
        assert!((past_end - n).norm() > 0.035, "3 cm past the end is off the bar");
    }
}
