//! Triangle meshes and the builders of the cell's shapes: swept tubes, z-aligned walls,
//! rings and plates with a round opening, boxes and balls. Every shape is shaded from both
//! sides, so a builder only has to get a normal's line right, not its sign.

use nalgebra::Vector3;
use std::f32::consts::TAU;

/// A point or direction in the insertion frame, mm.
pub(crate) type V3 = Vector3<f32>;

/// One vertex of a ring or row: position, normal, texture coordinates.
pub(crate) type Vert = (V3, V3, [f32; 2]);

/// An indexed triangle mesh with one material per triangle.
#[derive(Clone, Debug, Default)]
pub(crate) struct Mesh {
    pub pos: Vec<V3>,
    pub nrm: Vec<V3>,
    pub uv: Vec<[f32; 2]>,
    pub tris: Vec<[u32; 3]>,
    pub mat: Vec<u8>,
}

impl Mesh {
    fn vert(&mut self, (p, n, uv): Vert) -> u32 {
        self.pos.push(p);
        self.nrm.push(n);
        self.uv.push(uv);
        (self.pos.len() - 1) as u32
    }

    /// Joins consecutive rows of vertices by quads (two triangles each); `wrap` closes each
    /// row into a loop. Rows must have equal lengths.
    pub fn sheet(&mut self, rows: &[Vec<Vert>], wrap: bool, mat: u8) {
        let mut ids: Vec<Vec<u32>> = Vec::with_capacity(rows.len());
        for row in rows {
            ids.push(row.iter().map(|&v| self.vert(v)).collect());
        }
        for pair in ids.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            let n = a.len().min(b.len());
            let last = if wrap { n } else { n.saturating_sub(1) };
            for i in 0..last {
                let j = (i + 1) % n;
                self.tris.push([a[i], b[i], b[j]]);
                self.tris.push([a[i], b[j], a[j]]);
                self.mat.push(mat);
                self.mat.push(mat);
            }
        }
    }
}

/// Segments around a round part.
pub(crate) const AROUND: usize = 40;

fn circle(k: usize, n: usize) -> (f32, f32) {
    let a = TAU * k as f32 / n as f32;
    (a.cos(), a.sin())
}

/// The wall of a cylinder about the vertical line through `(cx, cy)`, from depth `z0` to `z1`.
pub(crate) fn wall(m: &mut Mesh, cx: f32, cy: f32, r: f32, z0: f32, z1: f32, mat: u8) {
    let row = |z: f32| {
        (0..AROUND)
            .map(|k| {
                let (c, s) = circle(k, AROUND);
                (
                    V3::new(cx + r * c, cy + r * s, z),
                    V3::new(c, s, 0.0),
                    [k as f32 / AROUND as f32, z],
                )
            })
            .collect::<Vec<_>>()
    };
    m.sheet(&[row(z0), row(z1)], true, mat);
}

/// A flat ring (or, with `r_in` 0, a disc) about `(cx, cy)` at depth `z`; with `z_in` the
/// inner edge sits at another depth (a chamfer's cone).
pub(crate) fn ring(m: &mut Mesh, c: (f32, f32), r_in: f32, r_out: f32, z: f32, z_in: f32, mat: u8) {
    // The cone's normal: up (−z) tilted toward the axis by the chamfer's slope.
    let (dr, dz) = (r_out - r_in, z_in - z);
    let len = dr.hypot(dz).max(1e-6);
    let row = |r: f32, zz: f32| {
        (0..AROUND)
            .map(|k| {
                let (co, si) = circle(k, AROUND);
                let n = V3::new(-co * dz / len, -si * dz / len, -dr / len);
                (
                    V3::new(c.0 + r * co, c.1 + r * si, zz),
                    n,
                    [c.0 + r * co, c.1 + r * si],
                )
            })
            .collect::<Vec<_>>()
    };
    m.sheet(&[row(r_in, z_in), row(r_out, z)], true, mat);
}

/// The top (at depth `z`) of the rectangle `[ox ± hx] x [oy ± hy]` with a round opening of
/// radius `r` about the origin, which must lie inside the rectangle with room to spare.
pub(crate) fn plate_top(
    m: &mut Mesh,
    (ox, oy, hx, hy): (f32, f32, f32, f32),
    r: f32,
    z: f32,
    mat: u8,
) {
    let mut angles: Vec<f32> = (0..AROUND)
        .map(|k| TAU * k as f32 / AROUND as f32)
        .collect();
    for (x, y) in [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)] {
        angles.push((oy + y).atan2(ox + x).rem_euclid(TAU));
    }
    angles.sort_by(f32::total_cmp);
    angles.dedup_by(|a, b| (*a - *b).abs() < 1e-5);
    let up = V3::new(0.0, 0.0, -1.0);
    let inner: Vec<Vert> = angles
        .iter()
        .map(|a| {
            let p = V3::new(r * a.cos(), r * a.sin(), z);
            (p, up, [p.x, p.y])
        })
        .collect();
    let outer: Vec<Vert> = angles
        .iter()
        .map(|a| {
            let (c, s) = (a.cos(), a.sin());
            // Where the ray from the origin leaves the rectangle.
            let tx = if c.abs() > 1e-6 {
                ((ox + hx.copysign(c)) / c).abs()
            } else {
                f32::INFINITY
            };
            let ty = if s.abs() > 1e-6 {
                ((oy + hy.copysign(s)) / s).abs()
            } else {
                f32::INFINITY
            };
            let t = tx.min(ty);
            let p = V3::new(t * c, t * s, z);
            (p, up, [p.x, p.y])
        })
        .collect();
    m.sheet(&[inner, outer], true, mat);
}

/// A box with centre `c`, axes `ax` (unit, orthogonal) and half-extents `half`.
pub(crate) fn cuboid(m: &mut Mesh, c: V3, ax: [V3; 3], half: [f32; 3], mat: u8) {
    for i in 0..3 {
        let (j, k) = ((i + 1) % 3, (i + 2) % 3);
        for s in [-1.0f32, 1.0] {
            let n = ax[i] * s;
            let centre = c + n * half[i];
            let (u, v) = (ax[j] * half[j], ax[k] * half[k]);
            let corner = |a: f32, b: f32| {
                let p = centre + u * a + v * b;
                (p, n, [p.dot(&ax[j]), p.dot(&ax[k])])
            };
            m.sheet(
                &[
                    vec![corner(-1.0, -1.0), corner(1.0, -1.0)],
                    vec![corner(-1.0, 1.0), corner(1.0, 1.0)],
                ],
                false,
                mat,
            );
        }
    }
}

/// A ball.
pub(crate) fn ball(m: &mut Mesh, c: V3, r: f32, mat: u8) {
    let rings = 14;
    let rows: Vec<Vec<Vert>> = (0..=rings)
        .map(|i| {
            let th = std::f32::consts::PI * i as f32 / rings as f32;
            (0..AROUND / 2)
                .map(|k| {
                    let (co, si) = circle(k, AROUND / 2);
                    let n = V3::new(th.sin() * co, th.sin() * si, th.cos());
                    (c + n * r, n, [k as f32 / 20.0, i as f32 / rings as f32])
                })
                .collect()
        })
        .collect();
    m.sheet(&rows, true, mat);
}

/// A tube of radius `r` swept along `line` (points and unit tangents), its cross-sections
/// spanned by `side` (a unit vector normal to every tangent: the bend is planar) and
/// `tangent × side`. Texture coordinates: arc length (mm) and the turn around.
pub(crate) fn tube(m: &mut Mesh, line: &[(V3, V3)], side: V3, r: f32, mat: u8) {
    let mut s = 0.0;
    let mut rows = Vec::with_capacity(line.len());
    for (i, &(p, t)) in line.iter().enumerate() {
        if i > 0 {
            s += (p - line[i - 1].0).norm();
        }
        let e2 = t.cross(&side);
        rows.push(
            (0..AROUND)
                .map(|k| {
                    let (c, si) = circle(k, AROUND);
                    let n = side * c + e2 * si;
                    (p + n * r, n, [s, k as f32 / AROUND as f32])
                })
                .collect(),
        );
    }
    m.sheet(&rows, true, mat);
}

/// A flat ring (disc with `r_in` 0) normal to `t` at `p`, spanned as [`tube`]'s sections.
pub(crate) fn cap(m: &mut Mesh, p: V3, t: V3, side: V3, r_in: f32, r_out: f32, mat: u8) {
    let e2 = t.cross(&side);
    let row = |r: f32| {
        (0..AROUND)
            .map(|k| {
                let (c, s) = circle(k, AROUND);
                let d = side * c + e2 * s;
                (p + d * r, t, [r * c, r * s])
            })
            .collect::<Vec<_>>()
    };
    m.sheet(&[row(r_in), row(r_out)], true, mat);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plate_top_covers_its_rectangle_less_the_opening() {
        let mut m = Mesh::default();
        let (ox, oy, hx, hy, r) = (3.0, -2.0, 20.0, 12.0, 4.0);
        plate_top(&mut m, (ox, oy, hx, hy), r, 0.0, 0);
        let area: f32 = m
            .tris
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| m.pos[i as usize]);
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .sum();
        // The polygonal opening is a little smaller than the circle.
        let want = 4.0 * hx * hy - std::f32::consts::PI * r * r;
        assert!((area - want).abs() < 0.02 * want, "{area} vs {want}");
        for p in &m.pos {
            assert!(p.x >= ox - hx - 1e-3 && p.x <= ox + hx + 1e-3);
            assert!(p.y >= oy - hy - 1e-3 && p.y <= oy + hy + 1e-3);
            assert!(p.xy().norm() >= r - 1e-3);
        }
    }
}
