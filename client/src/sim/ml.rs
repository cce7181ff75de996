//! Batch maximum-likelihood reference for the ball of one trial, independent of the
//! server's code: every robot's percepts over all frames (robots standing still) and
//! the simulator's true noise model, solved by multi-start Levenberg–Marquardt.
//!
//! Unknowns: the ball (x, y) and every robot's pose (x, y, θ); a localized robot's pose
//! has a Gaussian prior (its registered pose and σ), the others none. The cost is the
//! sum of squared normalized residuals of the bearings (ball, flag edges or centre,
//! goal posts) and of the relative distances (ball; a flag only where the percept
//! carries a distance — with camera noise a flag's distance is in its edges' width).
//! Each image's common bearing offset and common distance scale (gain·N(0, 1), the
//! simulator's correlation) are marginalized exactly: the residuals of one image are
//! whitened with the covariance D + g·gᵀ. With camera noise each edge counts with the
//! σ of blur plus a uniform pixel error (a Gaussian approximation of quantization).
//! Minima whose ball lies off the carpet (by more than 0.1 m) are dropped: the ball is
//! on the carpet.

use crate::frames::{Pose, Vec2, normalize_angle};
use crate::noise::NoiseModel;
use crate::proto;
use locus_proto::convert;
use nalgebra::{DMatrix, DVector};

/// One image of one robot.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MlFrame {
    pub ball: Option<proto::BallPercept>,
    pub flags: Vec<proto::FlagPercept>,
    pub goals: Vec<proto::GoalPercept>,
}

/// One robot's images; `prior`: a localized robot's pose and its σ (m, rad).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MlRobot {
    pub frames: Vec<MlFrame>,
    pub prior: Option<(Pose, f64, f64)>,
}

/// Search settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MlOptions {
    /// Ball starts: a grid of nx × ny cell centres over the carpet.
    pub grid: (usize, usize),
    /// Minima up to this much above the best cost (χ² units) are returned.
    pub margin: f64,
    /// Minima whose balls are nearer than this are one, m.
    pub separation_m: f64,
    pub max_iterations: usize,
}

impl Default for MlOptions {
    fn default() -> Self {
        Self {
            grid: (7, 5),
            margin: 9.21,
            separation_m: 0.05,
            max_iterations: 80,
        }
    }
}

/// One local minimum: the ball, every robot's pose, and the cost (χ²).
#[derive(Debug, Clone, PartialEq)]
pub struct MlSolution {
    pub ball: (f64, f64),
    pub poses: Vec<Pose>,
    pub cost: f64,
}

#[derive(Debug, Clone, Copy)]
enum Target {
    Ball,
    FlagCentre(usize),
    FlagLeft(usize),
    FlagRight(usize),
    Post(usize, bool),
    FlagDistance(usize),
}

/// A measurement: what it sees, its value, its own σ and its gain on the image's
/// common factor.
#[derive(Debug, Clone, Copy)]
struct Meas {
    target: Target,
    z: f64,
    sigma: f64,
    gain: f64,
}

#[derive(Debug, Clone, Default)]
struct FrameMeas {
    bearings: Vec<Meas>,
    /// Relative: residual z/h − 1.
    distances: Vec<Meas>,
}

#[derive(Debug, Clone)]
struct RobotMeas {
    frames: Vec<FrameMeas>,
    prior: Option<(Pose, f64, f64)>,
    /// Mean ball bearing and distance (for the start poses).
    ball_mean: Option<(f64, f64)>,
}

/// The problem, with the percepts turned into measurements.
#[derive(Debug, Clone)]
pub struct MlProblem {
    flags: Vec<(Vec2, f64)>,
    goals: Vec<(Vec2, Vec2)>,
    carpet: (f64, f64, f64, f64),
    robots: Vec<RobotMeas>,
}

fn floor(s: f64) -> f64 {
    s.max(1e-9)
}

impl MlProblem {
    pub fn new(map: &proto::FieldMap, noise: &NoiseModel, robots: &[MlRobot]) -> Self {
        let flags: Vec<(Vec2, f64)> = map
            .landmarks
            .iter()
            .map(|l| (convert::point(l.position), l.radius))
            .collect();
        let goals: Vec<(Vec2, Vec2)> = map
            .goals
            .iter()
            .map(|g| (convert::point(g.left_post), convert::point(g.right_post)))
            .collect();
        let c = map.carpet.unwrap_or_default();
        let ball_radius = if map.ball_radius > 0.0 {
            map.ball_radius
        } else {
            0.042
        };
        let robots = robots
            .iter()
            .map(|r| {
                let mut n = 0.0;
                let (mut sb, mut cb, mut sd) = (0.0, 0.0, 0.0);
                let frames = r
                    .frames
                    .iter()
                    .map(|f| {
                        if let Some(b) = &f.ball {
                            n += 1.0;
                            sb += b.bearing.sin();
                            cb += b.bearing.cos();
                            sd += b.distance;
                        }
                        frame_meas(map, noise, ball_radius, f)
                    })
                    .collect();
                RobotMeas {
                    frames,
                    prior: r.prior,
                    ball_mean: (n > 0.0).then(|| (sb.atan2(cb), sd / n)),
                }
            })
            .collect();
        Self {
            flags,
            goals,
            carpet: (c.x_min, c.x_max, c.y_min, c.y_max),
            robots,
        }
    }

    fn unknowns(&self) -> usize {
        2 + 3 * self.robots.len()
    }

    fn predict_bearing(&self, t: Target, pose: &Pose, ball: Vec2) -> f64 {
        match t {
            Target::Ball => pose.observe(ball).0,
            Target::FlagCentre(i) | Target::FlagDistance(i) => pose.observe(self.flags[i].0).0,
            Target::FlagLeft(i) | Target::FlagRight(i) => {
                let (b, d) = pose.observe(self.flags[i].0);
                let half = (self.flags[i].1 / d.max(1e-6)).min(0.999).asin();
                if matches!(t, Target::FlagLeft(_)) {
                    b + half
                } else {
                    b - half
                }
            }
            Target::Post(g, left) => {
                let p = if left {
                    self.goals[g].0
                } else {
                    self.goals[g].1
                };
                pose.observe(p).0
            }
        }
    }

    fn predict_distance(&self, t: Target, pose: &Pose, ball: Vec2) -> f64 {
        match t {
            Target::Ball => pose.observe(ball).1,
            Target::FlagDistance(i) => pose.observe(self.flags[i].0).1,
            _ => 0.0,
        }
        .max(1e-3)
    }

    /// Appends robot `r`'s whitened residuals (over at most `max_frames` frames).
    fn robot_residuals(
        &self,
        r: usize,
        pose: &Pose,
        ball: Vec2,
        max_frames: usize,
        out: &mut Vec<f64>,
    ) {
        let robot = &self.robots[r];
        let mut res = Vec::with_capacity(8);
        for f in robot.frames.iter().take(max_frames) {
            res.clear();
            for m in &f.bearings {
                res.push(normalize_angle(
                    m.z - self.predict_bearing(m.target, pose, ball),
                ));
            }
            whiten(&res, &f.bearings, out);
            res.clear();
            for m in &f.distances {
                res.push(m.z / self.predict_distance(m.target, pose, ball) - 1.0);
            }
            whiten(&res, &f.distances, out);
        }
        if let Some((p0, sxy, st)) = robot.prior {
            out.push((pose.x - p0.x) / floor(sxy));
            out.push((pose.y - p0.y) / floor(sxy));
            out.push(normalize_angle(pose.theta - p0.theta) / floor(st));
        }
    }

    fn residuals(&self, p: &DVector<f64>) -> DVector<f64> {
        let ball = Vec2::new(p[0], p[1]);
        let mut out = Vec::new();
        for r in 0..self.robots.len() {
            let pose = Pose {
                x: p[2 + 3 * r],
                y: p[3 + 3 * r],
                theta: p[4 + 3 * r],
            };
            self.robot_residuals(r, &pose, ball, usize::MAX, &mut out);
        }
        DVector::from_vec(out)
    }

    /// The cost (χ²) at a ball and poses.
    pub fn cost(&self, ball: (f64, f64), poses: &[Pose]) -> f64 {
        self.residuals(&self.pack(ball, poses)).norm_squared()
    }

    fn pack(&self, ball: (f64, f64), poses: &[Pose]) -> DVector<f64> {
        let mut p = DVector::zeros(self.unknowns());
        p[0] = ball.0;
        p[1] = ball.1;
        for (r, q) in poses.iter().enumerate() {
            p[2 + 3 * r] = q.x;
            p[3 + 3 * r] = q.y;
            p[4 + 3 * r] = q.theta;
        }
        p
    }

    /// A start pose for robot `r` with the ball at `ball`: on the circle of its mean
    /// ball distance, facing so the ball is at its mean bearing, at the angle around
    /// the ball where its landmarks fit best.
    fn start_pose(&self, r: usize, ball: Vec2) -> Pose {
        let robot = &self.robots[r];
        if let Some((p, _, _)) = robot.prior {
            return p;
        }
        let (bb, bd) = robot.ball_mean.unwrap_or((0.0, 1.0));
        let mut best = (f64::INFINITY, Pose::new(ball.x - bd, ball.y, bb));
        let mut out = Vec::new();
        for k in 0..72 {
            let phi = k as f64 * std::f64::consts::TAU / 72.0;
            let pose = Pose::new(
                ball.x - bd * phi.cos(),
                ball.y - bd * phi.sin(),
                normalize_angle(phi - bb),
            );
            out.clear();
            self.robot_residuals(r, &pose, ball, 5, &mut out);
            let c: f64 = out.iter().map(|x| x * x).sum();
            if c < best.0 {
                best = (c, pose);
            }
        }
        best.1
    }

    /// Levenberg–Marquardt from `p` with forward-difference Jacobians.
    fn minimize(&self, mut p: DVector<f64>, max_iterations: usize) -> (DVector<f64>, f64) {
        let n = p.len();
        let mut r = self.residuals(&p);
        let mut cost = r.norm_squared();
        let mut lambda: f64 = 1e-3;
        for _ in 0..max_iterations {
            let mut j = DMatrix::zeros(r.len(), n);
            for k in 0..n {
                let h = 1e-7 * (1.0 + p[k].abs());
                let mut q = p.clone();
                q[k] += h;
                let rq = self.residuals(&q);
                j.set_column(k, &((rq - &r) / h));
            }
            let jtj = j.tr_mul(&j);
            let jtr = j.tr_mul(&r);
            let mut improved = false;
            while lambda < 1e12 {
                let mut a = jtj.clone();
                for i in 0..n {
                    a[(i, i)] += lambda * jtj[(i, i)].max(1e-9);
                }
                let Some(ch) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let delta = ch.solve(&(-&jtr));
                let q = &p + &delta;
                let rq = self.residuals(&q);
                let cq = rq.norm_squared();
                if cq.is_finite() && cq < cost {
                    let gain = cost - cq;
                    p = q;
                    r = rq;
                    cost = cq;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = gain > 1e-12 * (1.0 + cost) || delta.norm() > 1e-10;
                    break;
                }
                lambda *= 4.0;
            }
            if !improved {
                break;
            }
        }
        for r in 0..self.robots.len() {
            p[4 + 3 * r] = normalize_angle(p[4 + 3 * r]);
        }
        (p, cost)
    }

    /// Every distinct local minimum within `o.margin` of the best, best first.
    pub fn solve(&self, o: &MlOptions) -> Vec<MlSolution> {
        let (x0, x1, y0, y1) = self.carpet;
        let (nx, ny) = (o.grid.0.max(1), o.grid.1.max(1));
        let mut found: Vec<MlSolution> = Vec::new();
        for i in 0..nx {
            for k in 0..ny {
                let ball = Vec2::new(
                    x0 + (i as f64 + 0.5) / nx as f64 * (x1 - x0),
                    y0 + (k as f64 + 0.5) / ny as f64 * (y1 - y0),
                );
                let poses: Vec<Pose> = (0..self.robots.len())
                    .map(|r| self.start_pose(r, ball))
                    .collect();
                let (p, cost) =
                    self.minimize(self.pack((ball.x, ball.y), &poses), o.max_iterations);
                let (bx, by) = (p[0], p[1]);
                let on_carpet =
                    bx >= x0 - 0.1 && bx <= x1 + 0.1 && by >= y0 - 0.1 && by <= y1 + 0.1;
                if !cost.is_finite() || !on_carpet {
                    continue;
                }
                found.push(MlSolution {
                    ball: (bx, by),
                    poses: (0..self.robots.len())
                        .map(|r| Pose::new(p[2 + 3 * r], p[3 + 3 * r], p[4 + 3 * r]))
                        .collect(),
                    cost,
                });
            }
        }
        found.sort_by(|a, b| a.cost.total_cmp(&b.cost));
        let best = found.first().map_or(0.0, |s| s.cost);
        let mut kept: Vec<MlSolution> = Vec::new();
        for s in found {
            if s.cost > best + o.margin {
                break;
            }
            let distinct = kept
                .iter()
                .all(|k| (k.ball.0 - s.ball.0).hypot(k.ball.1 - s.ball.1) >= o.separation_m);
            if distinct {
                kept.push(s);
            }
        }
        kept
    }
}

/// Appends residuals `r` of one image's measurements `m` whitened with the covariance
/// diag(σ²) + g·gᵀ (the image's common factor marginalized):
/// r̃ − β·u·(uᵀr̃) with r̃ = r/σ, u = g/σ and β = (1 − 1/√(1 + |u|²))/|u|².
fn whiten(r: &[f64], m: &[Meas], out: &mut Vec<f64>) {
    let start = out.len();
    let (mut uu, mut ur) = (0.0, 0.0);
    for (ri, mi) in r.iter().zip(m) {
        let s = floor(mi.sigma);
        let (rt, u) = (ri / s, mi.gain / s);
        uu += u * u;
        ur += u * rt;
        out.push(rt);
    }
    if uu <= 1e-300 {
        return;
    }
    let beta = (1.0 - 1.0 / (1.0 + uu).sqrt()) / uu;
    for (o, mi) in out[start..].iter_mut().zip(m) {
        *o -= beta * (mi.gain / floor(mi.sigma)) * ur;
    }
}

/// The measurements of one image under `noise`.
fn frame_meas(
    map: &proto::FieldMap,
    noise: &NoiseModel,
    ball_radius: f64,
    f: &MlFrame,
) -> FrameMeas {
    let mut out = FrameMeas::default();
    let cam = noise.camera;
    let edge = |z: f64| cam.map_or(0.0, |c| c.edge_sigma_rad(z, 0.0));
    if let Some(b) = &f.ball {
        let (gain, own) = noise.ball_bearing;
        let (sb, sd) = match cam {
            Some(_) => {
                let s = edge(b.bearing);
                (
                    s / 2f64.sqrt(),
                    b.distance * 2f64.sqrt() * s / (2.0 * ball_radius),
                )
            }
            None => (own, noise.ball_distance),
        };
        out.bearings.push(Meas {
            target: Target::Ball,
            z: b.bearing,
            sigma: sb,
            gain,
        });
        out.distances.push(Meas {
            target: Target::Ball,
            z: b.distance,
            sigma: sd,
            gain: noise.distance_common,
        });
    }
    for p in &f.flags {
        let Some(i) = map.landmarks.iter().position(|l| l.id == p.landmark_id) else {
            continue;
        };
        let (gain, own) = noise.flag_bearing;
        if cam.is_some() {
            for (t, z) in [
                (Target::FlagLeft(i), p.left_bearing),
                (Target::FlagRight(i), p.right_bearing),
            ] {
                out.bearings.push(Meas {
                    target: t,
                    z,
                    sigma: edge(z),
                    gain,
                });
            }
        } else {
            let z = normalize_angle(
                p.right_bearing + 0.5 * normalize_angle(p.left_bearing - p.right_bearing),
            );
            out.bearings.push(Meas {
                target: Target::FlagCentre(i),
                z,
                sigma: own,
                gain,
            });
        }
        if let Some(d) = p.distance {
            out.distances.push(Meas {
                target: Target::FlagDistance(i),
                z: d,
                sigma: noise.flag_distance,
                gain: noise.distance_common,
            });
        }
    }
    for g in &f.goals {
        let Some(i) = map.goals.iter().position(|x| x.id == g.goal_id) else {
            continue;
        };
        let (gain, own) = noise.goal_bearing;
        for (left, z) in [(true, g.left_post_bearing), (false, g.right_post_bearing)] {
            if let Some(z) = z {
                out.bearings.push(Meas {
                    target: Target::Post(i, left),
                    z,
                    sigma: if cam.is_some() { edge(z) } else { own },
                    gain,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::{ball_percept, flag_percept, goal_percept};

    fn map() -> proto::FieldMap {
        convert::map_to_proto(&locus_field::presets::four_legged_2005())
    }

    fn exact(
        map: &proto::FieldMap,
        pose: &Pose,
        ball: (f64, f64),
        flag: Option<usize>,
        goal: Option<usize>,
        distance: bool,
    ) -> MlRobot {
        let mut f = MlFrame {
            ball: Some(ball_percept(pose, ball.0, ball.1)),
            ..Default::default()
        };
        if let Some(i) = flag {
            let mut p = flag_percept(pose, &map.landmarks[i]).unwrap();
            if distance {
                p.distance = Some(pose.observe(convert::point(map.landmarks[i].position)).1);
            }
            f.flags.push(p);
        }
        if let Some(g) = goal {
            f.goals.push(goal_percept(pose, &map.goals[g]).unwrap());
        }
        MlRobot {
            frames: vec![f; 10],
            prior: None,
        }
    }

    #[test]
    fn exact_percepts_give_the_true_ball() {
        let map = map();
        let ball = (0.4, 0.3);
        let robots = vec![
            exact(&map, &Pose::new(-0.5, -0.4, 1.2), ball, Some(1), None, true),
            exact(&map, &Pose::new(1.5, -0.3, 0.6), ball, None, Some(0), false),
            exact(&map, &Pose::new(0.9, 1.2, 1.0), ball, Some(0), None, true),
        ];
        for noise in [NoiseModel::default(), NoiseModel::camera()] {
            let p = MlProblem::new(&map, &noise, &robots);
            let s = p.solve(&MlOptions::default());
            let e = (s[0].ball.0 - ball.0).hypot(s[0].ball.1 - ball.1);
            assert!(e < 1e-3, "{:?}: error {e} m, {s:?}", noise.kind());
        }
    }

    #[test]
    fn two_robots_whose_loci_cross_twice_give_both_crossings() {
        let map = map();
        let ball = (0.5, 0.2);
        // Each robot's ball locus is a circle around its flag; the flags at
        // (1.35, ±1.95) put the crossings mirrored in x = 1.35, both on the carpet.
        let robots = vec![
            exact(&map, &Pose::new(-0.5, 0.5, 0.4), ball, Some(0), None, true),
            exact(
                &map,
                &Pose::new(-0.3, -0.6, -0.2),
                ball,
                Some(2),
                None,
                true,
            ),
        ];
        let ghost = (2.0 * 1.35 - ball.0, ball.1);
        let near = |s: &[MlSolution], q: (f64, f64)| {
            s.iter()
                .any(|x| (x.ball.0 - q.0).hypot(x.ball.1 - q.1) < 1e-3)
        };
        for noise in [NoiseModel::default(), NoiseModel::camera()] {
            let p = MlProblem::new(&map, &noise, &robots);
            let s = p.solve(&MlOptions::default());
            assert!(near(&s, ball) && near(&s, ghost), "{s:?}");
            assert_eq!(s.len(), 2, "{s:?}");
            assert!(s[1].cost < 1e-6, "{s:?}");
        }
    }
}
