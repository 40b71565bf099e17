//! Signed distances (mm) of the cell's shapes, in the insertion frame: origin at the hole's
//! centre on the connector's rim (or the part's surface), z into the part.
//!
//! Every distance is exact or a lower bound (Lipschitz ≤ 1), as sphere tracing needs.

use nalgebra::{Vector2, Vector3};

pub(crate) type V = Vector3<f32>;

/// One solid.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Shape {
    /// A flat-ended cylinder from `a` to `b` of radius `r`.
    Cylinder { a: V, b: V, r: f32 },
    /// A ring about the z axis: radii `r_in..r_out`, from `z0` (nearer the camera) to `z1`,
    /// its edges rounded by `round`.
    Ring {
        r_in: f32,
        r_out: f32,
        z0: f32,
        z1: f32,
        round: f32,
    },
    /// A box of centre `c` and half sides `half`, edges rounded by `round`.
    RoundBox { c: V, half: V, round: f32 },
    /// A ball.
    Ball { c: V, r: f32 },
}

impl Shape {
    pub(crate) fn distance(&self, p: &V) -> f32 {
        match *self {
            Shape::Cylinder { a, b, r } => capped_cylinder(p, &a, &b, r),
            Shape::Ring {
                r_in,
                r_out,
                z0,
                z1,
                round,
            } => {
                let q = Vector2::new(p.xy().norm(), p.z);
                let c = Vector2::new(0.5 * (r_in + r_out), 0.5 * (z0 + z1));
                let half = Vector2::new(0.5 * (r_out - r_in), 0.5 * (z1 - z0));
                rounded_rect(&(q - c), &half, round)
            }
            Shape::RoundBox { c, half, round } => {
                let q = (p - c).abs() - half + V::repeat(round);
                q.sup(&V::zeros()).norm() + q.max().min(0.0) - round
            }
            Shape::Ball { c, r } => (p - c).norm() - r,
        }
    }

    /// A sphere that holds the shape: `(centre, radius)`.
    pub(crate) fn bounds(&self) -> (V, f32) {
        match *self {
            Shape::Cylinder { a, b, r } => ((a + b) * 0.5, 0.5 * (b - a).norm() + r),
            Shape::Ring { r_out, z0, z1, .. } => {
                let h = 0.5 * (z1 - z0);
                (V::new(0.0, 0.0, 0.5 * (z0 + z1)), r_out.hypot(h))
            }
            Shape::RoundBox { c, half, .. } => (c, half.norm()),
            Shape::Ball { c, r } => (c, r),
        }
    }
}

/// A rectangle of half sides `half` about the origin with corners rounded by `round`.
fn rounded_rect(p: &Vector2<f32>, half: &Vector2<f32>, round: f32) -> f32 {
    let round = round.min(half.x).min(half.y);
    let q = p.abs() - half + Vector2::repeat(round);
    q.sup(&Vector2::zeros()).norm() + q.max().min(0.0) - round
}

/// Exact distance to a capped cylinder (after Íñigo Quílez's formula).
fn capped_cylinder(p: &V, a: &V, b: &V, r: f32) -> f32 {
    let ba = b - a;
    let pa = p - a;
    let baba = ba.dot(&ba);
    if baba <= 1e-12 {
        return (p - a).norm() - r;
    }
    let paba = pa.dot(&ba);
    let x = (pa * baba - ba * paba).norm() - r * baba;
    let y = (paba - 0.5 * baba).abs() - 0.5 * baba;
    let x2 = x * x;
    let y2 = y * y * baba;
    let d = if x.max(y) < 0.0 {
        -x2.min(y2)
    } else {
        (if x > 0.0 { x2 } else { 0.0 }) + (if y > 0.0 { y2 } else { 0.0 })
    };
    d.signum() * d.abs().sqrt() / baba
}

/// A solid: a shape, less an optional cut, of one material.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Solid {
    pub shape: Shape,
    /// Removed from the shape (a bore, a lumen).
    pub cut: Option<Shape>,
    pub mat: u8,
    centre: V,
    radius: f32,
}

impl Solid {
    pub(crate) fn new(shape: Shape, cut: Option<Shape>, mat: u8) -> Solid {
        let (centre, radius) = shape.bounds();
        Solid {
            shape,
            cut,
            mat,
            centre,
            radius,
        }
    }

    fn distance(&self, p: &V) -> f32 {
        let d = self.shape.distance(p);
        match &self.cut {
            Some(c) => d.max(-c.distance(p)),
            None => d,
        }
    }
}

/// The table (a plane at `table_z`) and the solids on it.
#[derive(Clone, Debug)]
pub(crate) struct World {
    pub table_z: f32,
    pub table_mat: u8,
    pub solids: Vec<Solid>,
}

impl World {
    /// The distance to the nearest surface and its material.
    pub(crate) fn nearest(&self, p: &V) -> (f32, u8) {
        let mut best = (self.table_z - p.z, self.table_mat);
        for s in &self.solids {
            // A solid whose bounding sphere is farther than the best cannot be nearer.
            if (p - s.centre).norm() - s.radius >= best.0 {
                continue;
            }
            let d = s.distance(p);
            if d < best.0 {
                best = (d, s.mat);
            }
        }
        best
    }

    /// The distance alone.
    pub(crate) fn distance(&self, p: &V) -> f32 {
        self.nearest(p).0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient_at_most_one(shape: Shape, cut: Option<Shape>) {
        let solid = Solid::new(shape, cut, 0);
        let mut worst = 0f32;
        let h = 1e-2;
        for i in 0..2000u32 {
            let f = |k: u32| ((i.wrapping_mul(2_654_435_761).wrapping_add(k * 97)) % 1000) as f32;
            let p = V::new(f(1) / 25.0 - 20.0, f(2) / 25.0 - 20.0, f(3) / 25.0 - 20.0);
            for axis in 0..3 {
                let mut q = p;
                q[axis] += h;
                let g = (solid.distance(&q) - solid.distance(&p)).abs() / h;
                worst = worst.max(g);
            }
        }
        assert!(worst <= 1.0 + 1e-2, "{shape:?}: slope {worst}");
    }

    #[test]
    fn distances_never_overstate() {
        gradient_at_most_one(
            Shape::Cylinder {
                a: V::new(-3.0, 1.0, -10.0),
                b: V::new(2.0, 0.0, 4.0),
                r: 4.0,
            },
            Some(Shape::Cylinder {
                a: V::new(2.0, 0.0, 4.0),
                b: V::new(-0.5, 0.5, -3.0),
                r: 2.0,
            }),
        );
        gradient_at_most_one(
            Shape::Ring {
                r_in: 4.0,
                r_out: 6.0,
                z0: -12.0,
                z1: 0.0,
                round: 0.5,
            },
            None,
        );
        gradient_at_most_one(
            Shape::RoundBox {
                c: V::new(1.0, 2.0, 5.0),
                half: V::new(10.0, 8.0, 4.0),
                round: 1.0,
            },
            Some(Shape::Cylinder {
                a: V::new(0.0, 0.0, -1.0),
                b: V::new(0.0, 0.0, 6.0),
                r: 4.0,
            }),
        );
    }

    #[test]
    fn exact_where_it_is_easy() {
        let c = Shape::Cylinder {
            a: V::new(0.0, 0.0, 0.0),
            b: V::new(0.0, 0.0, 10.0),
            r: 2.0,
        };
        assert!((c.distance(&V::new(5.0, 0.0, 5.0)) - 3.0).abs() < 1e-4);
        assert!((c.distance(&V::new(0.0, 0.0, -4.0)) - 4.0).abs() < 1e-4);
        assert!((c.distance(&V::new(0.0, 0.0, 5.0)) + 2.0).abs() < 1e-4);
        let ring = Shape::Ring {
            r_in: 4.0,
            r_out: 6.0,
            z0: -10.0,
            z1: 0.0,
            round: 0.0,
        };
        assert!(ring.distance(&V::new(0.0, 0.0, -5.0)) > 3.99);
        assert!((ring.distance(&V::new(5.0, 0.0, -12.0)) - 2.0).abs() < 1e-4);
        let w = World {
            table_z: 30.0,
            table_mat: 7,
            solids: vec![Solid::new(c, None, 3)],
        };
        assert_eq!(w.nearest(&V::new(0.0, 0.0, 28.0)).1, 7);
        assert_eq!(w.nearest(&V::new(0.0, 0.0, 5.0)).1, 3);
    }
}
