//! Vectors and analytic ray–primitive intersections (millimetres, world = insertion frame).

use std::ops::{Add, Mul, Neg, Sub};

/// A 3-vector of f32.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct V3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

impl V3 {
    pub const fn new(x: f32, y: f32, z: f32) -> V3 {
        V3 { x, y, z }
    }
    #[inline]
    pub fn dot(self, o: V3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline]
    pub fn len(self) -> f32 {
        self.dot(self).sqrt()
    }
    /// Unit vector; the zero vector stays zero.
    #[inline]
    pub fn norm(self) -> V3 {
        let l = self.len();
        if l > 0.0 { self * (1.0 / l) } else { self }
    }
}

impl Add for V3 {
    type Output = V3;
    #[inline]
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for V3 {
    type Output = V3;
    #[inline]
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<f32> for V3 {
    type Output = V3;
    #[inline]
    fn mul(self, s: f32) -> V3 {
        V3::new(self.x * s, self.y * s, self.z * s)
    }
}
impl Neg for V3 {
    type Output = V3;
    #[inline]
    fn neg(self) -> V3 {
        V3::new(-self.x, -self.y, -self.z)
    }
}

/// Rays start this far along before a hit counts (mm).
pub(crate) const T_EPS: f32 = 1e-3;

/// The nearest hit so far along a ray.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Hit {
    /// Distance along the (unit) ray direction, mm.
    pub t: f32,
    /// Surface normal (not necessarily facing the ray).
    pub n: V3,
    /// Material index.
    pub mat: u8,
    /// Ambient-occlusion factor in (0, 1].
    pub ao: f32,
}

impl Hit {
    pub fn none() -> Hit {
        Hit {
            t: f32::INFINITY,
            n: V3::new(0.0, 0.0, 1.0),
            mat: 0,
            ao: 1.0,
        }
    }
    #[inline]
    fn take(&mut self, t: f32, n: V3, mat: u8, ao: f32) {
        if t > T_EPS && t < self.t {
            *self = Hit { t, n, mat, ao };
        }
    }
}

/// The scene primitives. The hole's axis is the world z axis, its opening at z = 0.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Prim {
    /// Infinite horizontal plane `z = z`, seen from above.
    Ground { z: f32, mat: u8 },
    /// Axis-aligned box, seen from outside; its top face has a circular cut of radius
    /// `cut_r` around the z axis (0 = none) through which rays fall into the hole.
    Block {
        min: V3,
        max: V3,
        cut_r: f32,
        mat: u8,
    },
    /// The hole: a 45° chamfer cone from radius `r + chamfer` at z = 0 down to `r` at
    /// z = −chamfer, a bore of radius `r` down to z = −depth, and a bottom disc.
    Hole {
        r: f32,
        chamfer: f32,
        depth: f32,
        mat: u8,
        mat_bottom: u8,
    },
    /// A boss around the z axis: outer wall of radius `r_out` from z = `z0` to 0, top
    /// annulus from `r_in` to `r_out` at z = 0.
    Boss {
        r_out: f32,
        r_in: f32,
        z0: f32,
        mat: u8,
    },
    /// A cylinder from `a` along unit `u` for `len`, radius `r`, with optional flat caps;
    /// the end cap shows `mat_lumen` inside radius `lumen_r` (a tube's bore).
    Segment {
        a: V3,
        u: V3,
        len: f32,
        r: f32,
        cap_start: bool,
        cap_end: bool,
        lumen_r: f32,
        mat: u8,
        mat_lumen: u8,
    },
    /// A sphere.
    Sphere { c: V3, r: f32, mat: u8 },
}

/// Smallest root of `a t² + 2 b t + c = 0` and the other, or `None`.
#[inline]
fn roots(a: f32, b: f32, c: f32) -> Option<(f32, f32)> {
    if a.abs() < 1e-12 {
        return None;
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let (t1, t2) = ((-b - s) / a, (-b + s) / a);
    Some(if t1 <= t2 { (t1, t2) } else { (t2, t1) })
}

impl Prim {
    /// Intersects the ray `o + t d` (unit `d`) and keeps the nearer hit in `best`.
    #[inline]
    pub fn intersect(&self, o: V3, d: V3, best: &mut Hit) {
        match *self {
            Prim::Ground { z, mat } => {
                if d.z < 0.0 {
                    best.take((z - o.z) / d.z, V3::new(0.0, 0.0, 1.0), mat, 1.0);
                }
            }
            Prim::Block {
                min,
                max,
                cut_r,
                mat,
            } => block(o, d, min, max, cut_r, mat, best),
            Prim::Hole {
                r,
                chamfer,
                depth,
                mat,
                mat_bottom,
            } => hole(o, d, r, chamfer, depth, mat, mat_bottom, best),
            Prim::Boss {
                r_out,
                r_in,
                z0,
                mat,
            } => {
                // Outer wall, entering root.
                let a = d.x * d.x + d.y * d.y;
                let b = o.x * d.x + o.y * d.y;
                let c = o.x * o.x + o.y * o.y - r_out * r_out;
                if let Some((t1, _)) = roots(a, b, c) {
                    let z = o.z + t1 * d.z;
                    if (z0..=0.0).contains(&z) {
                        let p = o + d * t1;
                        best.take(t1, V3::new(p.x / r_out, p.y / r_out, 0.0), mat, 1.0);
                    }
                }
                // Top annulus.
                if d.z < 0.0 {
                    let t = -o.z / d.z;
                    let p = o + d * t;
                    let rho2 = p.x * p.x + p.y * p.y;
                    if rho2 >= r_in * r_in && rho2 <= r_out * r_out {
                        best.take(t, V3::new(0.0, 0.0, 1.0), mat, 1.0);
                    }
                }
            }
            Prim::Segment {
                a,
                u,
                len,
                r,
                cap_start,
                cap_end,
                lumen_r,
                mat,
                mat_lumen,
            } => {
                let oc = o - a;
                let du = d.dot(u);
                let ou = oc.dot(u);
                let dp = d - u * du;
                let op = oc - u * ou;
                let qa = dp.dot(dp);
                let qb = op.dot(dp);
                let qc = op.dot(op) - r * r;
                if let Some((t1, _)) = roots(qa, qb, qc) {
                    let s = ou + t1 * du;
                    if (0.0..=len).contains(&s) {
                        best.take(t1, (op + dp * t1) * (1.0 / r), mat, 1.0);
                    }
                }
                if du.abs() > 1e-9 {
                    if cap_start {
                        let t = -ou / du;
                        let q = op + dp * t;
                        if q.dot(q) <= r * r {
                            best.take(t, -u, mat, 1.0);
                        }
                    }
                    if cap_end {
                        let t = (len - ou) / du;
                        let q = op + dp * t;
                        let q2 = q.dot(q);
                        if q2 <= r * r {
                            if q2 < lumen_r * lumen_r {
                                best.take(t, u, mat_lumen, 0.35);
                            } else {
                                best.take(t, u, mat, 1.0);
                            }
                        }
                    }
                }
            }
            Prim::Sphere { c, r, mat } => {
                let oc = o - c;
                if let Some((t1, _)) = roots(1.0, oc.dot(d), oc.dot(oc) - r * r) {
                    let p = o + d * t1;
                    best.take(t1, (p - c) * (1.0 / r), mat, 1.0);
                }
            }
        }
    }

    /// A bounding sphere `(centre, radius)`, or `None` for unbounded primitives.
    pub fn bound(&self) -> Option<(V3, f32)> {
        match *self {
            Prim::Ground { .. } => None,
            Prim::Block { min, max, .. } => Some(((min + max) * 0.5, (max - min).len() * 0.5)),
            Prim::Hole {
                r, chamfer, depth, ..
            } => {
                let rr = r + chamfer;
                Some((
                    V3::new(0.0, 0.0, -0.5 * depth),
                    (rr * rr + 0.25 * depth * depth).sqrt(),
                ))
            }
            Prim::Boss { r_out, z0, .. } => Some((
                V3::new(0.0, 0.0, 0.5 * z0),
                (r_out * r_out + 0.25 * z0 * z0).sqrt(),
            )),
            Prim::Segment { a, u, len, r, .. } => {
                Some((a + u * (0.5 * len), (0.25 * len * len + r * r).sqrt()))
            }
            Prim::Sphere { c, r, .. } => Some((c, r)),
        }
    }
}

#[allow(clippy::too_many_arguments)]
#[inline]
fn block(o: V3, d: V3, min: V3, max: V3, cut_r: f32, mat: u8, best: &mut Hit) {
    let mut t_near = f32::NEG_INFINITY;
    let mut t_far = f32::INFINITY;
    let mut axis = 0usize;
    let mut sign = 1.0f32;
    let (os, ds, mins, maxs) = (
        [o.x, o.y, o.z],
        [d.x, d.y, d.z],
        [min.x, min.y, min.z],
        [max.x, max.y, max.z],
    );
    for i in 0..3 {
        if ds[i].abs() < 1e-12 {
            if os[i] < mins[i] || os[i] > maxs[i] {
                return;
            }
            continue;
        }
        let inv = 1.0 / ds[i];
        let (mut t0, mut t1) = ((mins[i] - os[i]) * inv, (maxs[i] - os[i]) * inv);
        let mut s = -1.0;
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
            s = 1.0;
        }
        if t0 > t_near {
            t_near = t0;
            axis = i;
            sign = s;
        }
        t_far = t_far.min(t1);
    }
    if t_near > t_far || t_near <= T_EPS || t_near >= best.t {
        return;
    }
    let n = match axis {
        0 => V3::new(sign, 0.0, 0.0),
        1 => V3::new(0.0, sign, 0.0),
        _ => V3::new(0.0, 0.0, sign),
    };
    if axis == 2 && sign > 0.0 && cut_r > 0.0 {
        let p = o + d * t_near;
        if p.x * p.x + p.y * p.y < cut_r * cut_r {
            return; // falls into the hole
        }
    }
    best.take(t_near, n, mat, 1.0);
}

#[allow(clippy::too_many_arguments)]
#[inline]
fn hole(o: V3, d: V3, r: f32, chamfer: f32, depth: f32, mat: u8, mat_bottom: u8, best: &mut Hit) {
    // Only rays coming down through the opening can see the inside.
    if d.z >= 0.0 {
        return;
    }
    let t_open = -o.z / d.z;
    let p_open = o + d * t_open;
    let k = r + chamfer;
    if p_open.x * p_open.x + p_open.y * p_open.y > k * k {
        return;
    }
    // Chamfer cone rho = k + z for z in [-chamfer, 0].
    if chamfer > 0.0 {
        let ko = k + o.z;
        let a = d.x * d.x + d.y * d.y - d.z * d.z;
        let b = o.x * d.x + o.y * d.y - ko * d.z;
        let c = o.x * o.x + o.y * o.y - ko * ko;
        if let Some((t1, t2)) = roots(a, b, c) {
            for t in [t1, t2] {
                let p = o + d * t;
                if t > t_open - 1e-4 && p.z <= 0.0 && p.z >= -chamfer {
                    let rho = (p.x * p.x + p.y * p.y).sqrt().max(1e-6);
                    let n = V3::new(-p.x / rho, -p.y / rho, 1.0) * std::f32::consts::FRAC_1_SQRT_2;
                    best.take(t, n, mat, 0.9);
                    break;
                }
            }
        }
    }
    // Bore: the exiting root of the infinite cylinder rho = r.
    let a = d.x * d.x + d.y * d.y;
    let b = o.x * d.x + o.y * d.y;
    let c = o.x * o.x + o.y * o.y - r * r;
    if let Some((_, t2)) = roots(a, b, c) {
        let p = o + d * t2;
        if p.z <= -chamfer && p.z >= -depth {
            let ao = (1.0 + p.z / (1.5 * r + 1.0)).clamp(0.15, 1.0);
            best.take(t2, V3::new(-p.x / r, -p.y / r, 0.0), mat, ao);
        }
    }
    // Bottom disc.
    let t = (-depth - o.z) / d.z;
    let p = o + d * t;
    if p.x * p.x + p.y * p.y <= r * r {
        best.take(t, V3::new(0.0, 0.0, 1.0), mat_bottom, 0.2);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_down_the_axis_reaches_the_hole_bottom() {
        let hole = Prim::Hole {
            r: 5.0,
            chamfer: 1.0,
            depth: 10.0,
            mat: 1,
            mat_bottom: 2,
        };
        let block = Prim::Block {
            min: V3::new(-20.0, -20.0, -30.0),
            max: V3::new(20.0, 20.0, 0.0),
            cut_r: 6.0,
            mat: 3,
        };
        let o = V3::new(0.0, 0.0, 50.0);
        let d = V3::new(0.0, 0.0, -1.0);
        let mut h = Hit::none();
        block.intersect(o, d, &mut h);
        hole.intersect(o, d, &mut h);
        assert_eq!(h.mat, 2);
        assert!((h.t - 60.0).abs() < 1e-4);
        // Beside the hole the block top is hit at z = 0.
        let mut h = Hit::none();
        let o2 = V3::new(10.0, 0.0, 50.0);
        block.intersect(o2, d, &mut h);
        hole.intersect(o2, d, &mut h);
        assert_eq!(h.mat, 3);
        assert!((h.t - 50.0).abs() < 1e-4);
        // On the chamfer (rho = 5.5 → z = -0.5).
        let mut h = Hit::none();
        let o3 = V3::new(5.5, 0.0, 50.0);
        block.intersect(o3, d, &mut h);
        hole.intersect(o3, d, &mut h);
        assert_eq!(h.mat, 1);
        assert!((h.t - 50.5).abs() < 1e-3, "{}", h.t);
    }

    #[test]
    fn oblique_ray_hits_the_bore_wall() {
        let hole = Prim::Hole {
            r: 5.0,
            chamfer: 0.0,
            depth: 10.0,
            mat: 1,
            mat_bottom: 2,
        };
        // From (−4, 0, 0⁺) heading +x and down at 45°: meets the wall at x = 5, z = −9.
        let o = V3::new(-4.0, 0.0, 0.0) + V3::new(-1.0, 0.0, 1.0) * 10.0;
        let d = V3::new(1.0, 0.0, -1.0).norm();
        let mut h = Hit::none();
        hole.intersect(o, d, &mut h);
        assert_eq!(h.mat, 1);
        let p = o + d * h.t;
        assert!(
            (p.x - 5.0).abs() < 1e-3 && (p.z + 9.0).abs() < 1e-3,
            "{p:?}"
        );
    }

    #[test]
    fn segment_side_and_caps() {
        let seg = Prim::Segment {
            a: V3::new(0.0, 0.0, 0.0),
            u: V3::new(0.0, 0.0, 1.0),
            len: 10.0,
            r: 2.0,
            cap_start: true,
            cap_end: true,
            lumen_r: 1.0,
            mat: 1,
            mat_lumen: 2,
        };
        let mut h = Hit::none();
        seg.intersect(V3::new(-10.0, 0.0, 5.0), V3::new(1.0, 0.0, 0.0), &mut h);
        assert!((h.t - 8.0).abs() < 1e-4 && h.mat == 1);
        assert!((h.n.x + 1.0).abs() < 1e-4);
        let mut h = Hit::none();
        seg.intersect(V3::new(0.0, 0.0, 20.0), V3::new(0.0, 0.0, -1.0), &mut h);
        assert!((h.t - 10.0).abs() < 1e-4 && h.mat == 2, "{h:?}");
        let mut h = Hit::none();
        seg.intersect(V3::new(1.5, 0.0, -5.0), V3::new(0.0, 0.0, 1.0), &mut h);
        assert!((h.t - 5.0).abs() < 1e-4 && h.mat == 1);
    }

    #[test]
    fn sphere_and_boss() {
        let s = Prim::Sphere {
            c: V3::new(0.0, 0.0, 0.0),
            r: 1.0,
            mat: 4,
        };
        let mut h = Hit::none();
        s.intersect(V3::new(0.0, 0.0, 5.0), V3::new(0.0, 0.0, -1.0), &mut h);
        assert!((h.t - 4.0).abs() < 1e-5);
        let b = Prim::Boss {
            r_out: 3.0,
            r_in: 1.0,
            z0: -5.0,
            mat: 5,
        };
        let mut h = Hit::none();
        b.intersect(V3::new(10.0, 0.0, -2.0), V3::new(-1.0, 0.0, 0.0), &mut h);
        assert!((h.t - 7.0).abs() < 1e-4 && h.mat == 5);
        let mut h = Hit::none();
        b.intersect(V3::new(2.0, 0.0, 3.0), V3::new(0.0, 0.0, -1.0), &mut h);
        assert!((h.t - 3.0).abs() < 1e-4);
        let mut h = Hit::none();
        b.intersect(V3::new(0.5, 0.0, 3.0), V3::new(0.0, 0.0, -1.0), &mut h);
        assert!(h.t.is_infinite());
    }
}
