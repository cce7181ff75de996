//! Draws what the border-line camera sees from a pose on a walled field: carpet,
//! walls with writing on them, goal boxes, and pixel noise — so the simulator and the
//! tests feed the extractor real pixels rather than ready-made segments.

use super::camera::{Camera, Ray};
use super::image::{Class, ClassImage};
use crate::frames::Pose;
use crate::proto;
use rand::Rng;

/// A vertical rectangle standing on the floor line a–b (field frame).
#[derive(Debug, Clone, Copy)]
struct Quad {
    a: (f64, f64),
    b: (f64, f64),
    z_top: f64,
    class: Class,
    /// Index into `Scene::writing_on` for walls that carry writing.
    wall: Option<usize>,
}

/// A black patch on a wall: from `from` to `to` metres along the wall (from its
/// start), between heights `z_low` and `z_high`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Writing {
    pub from: f64,
    pub to: f64,
    pub z_low: f64,
    pub z_high: f64,
}

/// A box behind a goal mouth, drawn in the goal colour (floor included).
#[derive(Debug, Clone, Copy)]
struct GoalBox {
    corners: [(f64, f64); 4],
    class: Class,
}

/// The walled field as the renderer sees it.
#[derive(Debug, Clone)]
pub struct Scene {
    quads: Vec<Quad>,
    goal_boxes: Vec<GoalBox>,
    carpet: proto::Rect,
    writing_on: Vec<Vec<Writing>>,
}

fn class_of(color: i32) -> Class {
    match proto::Color::try_from(color).unwrap_or(proto::Color::Unspecified) {
        proto::Color::Blue | proto::Color::SkyBlue => Class::Blue,
        proto::Color::Yellow => Class::Yellow,
        proto::Color::White => Class::White,
        proto::Color::Green => Class::Green,
        _ => Class::Other,
    }
}

fn xy(v: &Option<proto::Vec2>) -> (f64, f64) {
    v.map_or((0.0, 0.0), |v| (v.x, v.y))
}

/// Letters of a word: 8 cm wide, 4 cm apart, 15–35 cm above the floor.
pub fn word(from: f64, letters: usize) -> Vec<Writing> {
    (0..letters)
        .map(|i| Writing {
            from: from + i as f64 * 0.12,
            to: from + i as f64 * 0.12 + 0.08,
            z_low: 0.15,
            z_high: 0.35,
        })
        .collect()
}

impl Scene {
    /// The map's walls and goals, with a word of writing in the middle of every wall
    /// longer than 1 m.
    pub fn from_map(map: &proto::FieldMap) -> Self {
        let mut quads = Vec::new();
        let mut writing_on = Vec::new();
        for w in &map.walls {
            let (a, b) = (xy(&w.start), xy(&w.end));
            let len = (b.0 - a.0).hypot(b.1 - a.1);
            let letters = ((len - 0.6) / 0.12).clamp(0.0, 12.0) as usize;
            let from = 0.5 * (len - letters as f64 * 0.12);
            quads.push(Quad {
                a,
                b,
                z_top: w.height,
                class: class_of(w.color),
                wall: Some(writing_on.len()),
            });
            writing_on.push(if len > 1.0 {
                word(from, letters)
            } else {
                Vec::new()
            });
        }
        let carpet = map.carpet.unwrap_or_default();
        let (cx, cy) = (
            0.5 * (carpet.x_min + carpet.x_max),
            0.5 * (carpet.y_min + carpet.y_max),
        );
        let mut goal_boxes = Vec::new();
        for g in &map.goals {
            let (l, r) = (xy(&g.left_post), xy(&g.right_post));
            let class = class_of(g.color);
            // Behind the goal line: away from the field centre.
            let (ex, ey) = (l.0 - r.0, l.1 - r.1);
            let len = ex.hypot(ey).max(1e-9);
            let (mut nx, mut ny) = (ey / len, -ex / len);
            if nx * (l.0 - cx) + ny * (l.1 - cy) < 0.0 {
                (nx, ny) = (-nx, -ny);
            }
            let back = |p: (f64, f64)| (p.0 + nx * g.depth, p.1 + ny * g.depth);
            for (a, b) in [(l, back(l)), (back(l), back(r)), (back(r), r)] {
                quads.push(Quad {
                    a,
                    b,
                    z_top: g.height,
                    class,
                    wall: None,
                });
            }
            goal_boxes.push(GoalBox {
                corners: [l, back(l), back(r), r],
                class,
            });
        }
        Self {
            quads,
            goal_boxes,
            carpet,
            writing_on,
        }
    }

    /// Replaces the writing on wall `wall` (index into the map's walls).
    pub fn set_writing(&mut self, wall: usize, patches: Vec<Writing>) {
        if let Some(w) = self.writing_on.get_mut(wall) {
            *w = patches;
        }
    }

    /// Removes all writing.
    pub fn without_writing(mut self) -> Self {
        self.writing_on.iter_mut().for_each(Vec::clear);
        self
    }

    /// The class seen along a ray from `origin` (field frame, z up) in `dir`.
    fn trace(&self, origin: [f64; 3], dir: [f64; 3]) -> Class {
        let mut best_t = f64::INFINITY;
        let mut best = Class::Other;
        for q in &self.quads {
            let (sx, sy) = (q.b.0 - q.a.0, q.b.1 - q.a.1);
            let den = dir[0] * sy - dir[1] * sx;
            if den.abs() < 1e-12 {
                continue;
            }
            let (wx, wy) = (q.a.0 - origin[0], q.a.1 - origin[1]);
            let t = (wx * sy - wy * sx) / den;
            let s = (wx * dir[1] - wy * dir[0]) / den;
            if t <= 1e-9 || t >= best_t || !(0.0..=1.0).contains(&s) {
                continue;
            }
            let z = origin[2] + t * dir[2];
            if !(0.0..=q.z_top).contains(&z) {
                continue;
            }
            best_t = t;
            best = q.class;
            if let Some(w) = q.wall {
                let along = s * sx.hypot(sy);
                let on_writing = self.writing_on[w]
                    .iter()
                    .any(|p| (p.from..=p.to).contains(&along) && (p.z_low..=p.z_high).contains(&z));
                if on_writing {
                    best = Class::Black;
                }
            }
        }
        if dir[2] < -1e-12 {
            let t = origin[2] / -dir[2];
            if t < best_t {
                let (x, y) = (origin[0] + t * dir[0], origin[1] + t * dir[1]);
                return self.floor_class(x, y);
            }
        }
        best
    }

    fn floor_class(&self, x: f64, y: f64) -> Class {
        for g in &self.goal_boxes {
            if inside(&g.corners, (x, y)) {
                return g.class;
            }
        }
        let c = &self.carpet;
        if (c.x_min..=c.x_max).contains(&x) && (c.y_min..=c.y_max).contains(&y) {
            Class::Green
        } else {
            Class::Other
        }
    }

    /// The classified image from `pose` (field frame; the camera above the robot's
    /// origin), with a share `noise` of pixels replaced by random classes.
    pub fn render(
        &self,
        camera: &Camera,
        pose: &Pose,
        noise: f64,
        rng: &mut impl Rng,
    ) -> ClassImage {
        self.render_with(&RayTable::new(camera, 1), pose, noise, rng)
    }

    /// `render` through precomputed rays, drawing only the table's columns (the others
    /// stay `Other`): what the simulator uses for every frame.
    pub fn render_with(
        &self,
        rays: &RayTable,
        pose: &Pose,
        noise: f64,
        rng: &mut impl Rng,
    ) -> ClassImage {
        let cam = &rays.camera;
        let mut img = ClassImage::new(cam.width, cam.height);
        let (s, c) = pose.theta.sin_cos();
        let origin = [pose.x, pose.y, cam.height_m];
        const NOISE_CLASSES: [Class; 4] = [Class::Other, Class::Green, Class::White, Class::Black];
        for (k, &v) in rays.columns.iter().enumerate() {
            for u in 0..cam.width {
                let r = rays.rays[k * cam.width + u];
                let dir = [c * r[0] - s * r[1], s * r[0] + c * r[1], r[2]];
                let mut class = self.trace(origin, dir);
                if noise > 0.0 && rng.random::<f64>() < noise {
                    class = NOISE_CLASSES[rng.random_range(0..NOISE_CLASSES.len())];
                }
                img.set(u, v, class);
            }
        }
        img
    }
}

/// The viewing ray of every pixel centre in every `step`-th column of a camera, so
/// rendering many frames does not invert the lens distortion per pixel each time.
#[derive(Debug, Clone)]
pub struct RayTable {
    camera: Camera,
    columns: Vec<usize>,
    rays: Vec<Ray>,
}

impl RayTable {
    pub fn new(camera: &Camera, step: usize) -> Self {
        let columns: Vec<usize> = (0..camera.height).step_by(step.max(1)).collect();
        let mut rays = Vec::with_capacity(columns.len() * camera.width);
        for &v in &columns {
            for u in 0..camera.width {
                rays.push(camera.ray(u as f64 + 0.5, v as f64 + 0.5));
            }
        }
        Self {
            camera: *camera,
            columns,
            rays,
        }
    }
}

/// Whether `p` lies inside the convex quadrilateral `q` (either winding).
fn inside(q: &[(f64, f64); 4], p: (f64, f64)) -> bool {
    let mut sign = 0.0;
    for i in 0..4 {
        let (a, b) = (q[i], q[(i + 1) % 4]);
        let cross = (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0);
        if cross != 0.0 {
            if sign != 0.0 && cross.signum() != sign {
                return false;
            }
            sign = cross.signum();
        }
    }
    true
}
