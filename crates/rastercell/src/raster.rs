//! The z-buffer: triangles clipped at the near plane, projected, and scanned at pixel
//! centres with edge functions; depth and the barycentric coordinates of the original triangle
//! interpolated perspective-correctly (linearly in `1/z`). The same scan fills the light's
//! orthographic shadow map.

use crate::mesh::{Mesh, V3};
use nalgebra::Isometry3;

/// Nearest camera depth drawn, mm: triangles are clipped here.
pub(crate) const NEAR_MM: f32 = 2.0;

/// No triangle at this pixel.
pub(crate) const NONE: u32 = u32::MAX;

/// A pinhole camera: `world_from_camera` (OpenCV axes, mm) and its intrinsics in pixels.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Pinhole {
    pub world_from_camera: Isometry3<f32>,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Pinhole {
    /// Pixel coordinates (pixel `i` covers `[i, i + 1)`) and camera depth of a world point.
    #[cfg_attr(not(test), allow(dead_code))]
    pub fn project(&self, p: &V3) -> Option<(f32, f32, f32)> {
        let q = self.world_from_camera.inverse_transform_point(&(*p).into());
        (q.z > 1e-3).then(|| {
            (
                self.fx * q.x / q.z + self.cx,
                self.fy * q.y / q.z + self.cy,
                q.z,
            )
        })
    }

    /// The world point at camera depth `z` on the ray through pixel position `(u, v)`.
    pub fn unproject(&self, u: f32, v: f32, z: f32) -> V3 {
        let q = V3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z);
        self.world_from_camera.transform_point(&q.into()).coords
    }
}

/// What the camera sees at each pixel: camera depth (mm, infinite where nothing), the
/// triangle, and its barycentric weights of the triangle's first two vertices.
#[derive(Clone, Debug)]
pub(crate) struct GBuffer {
    pub w: usize,
    pub h: usize,
    pub z: Vec<f32>,
    pub tri: Vec<u32>,
    pub bary: Vec<[f32; 2]>,
}

/// Calls `f(index, weights)` for every pixel centre inside the screen triangle `v`.
fn scan(v: [[f32; 2]; 3], w: usize, h: usize, mut f: impl FnMut(usize, [f32; 3])) {
    let edge = |a: [f32; 2], b: [f32; 2], p: [f32; 2]| {
        (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
    };
    let area = edge(v[0], v[1], v[2]);
    if !area.is_finite() || area.abs() < 1e-10 {
        return;
    }
    let inv = 1.0 / area;
    let lo = |k: usize| v[0][k].min(v[1][k]).min(v[2][k]);
    let hi = |k: usize| v[0][k].max(v[1][k]).max(v[2][k]);
    // Pixel centres x + 0.5 within the box.
    let x0 = (lo(0) - 0.5).ceil().max(0.0);
    let x1 = (hi(0) - 0.5).floor().min(w as f32 - 1.0);
    let y0 = (lo(1) - 0.5).ceil().max(0.0);
    let y1 = (hi(1) - 0.5).floor().min(h as f32 - 1.0);
    if !(x0 <= x1 && y0 <= y1) {
        return;
    }
    let (x0, x1, y0, y1) = (x0 as usize, x1 as usize, y0 as usize, y1 as usize);
    for y in y0..=y1 {
        let py = y as f32 + 0.5;
        for x in x0..=x1 {
            let p = [x as f32 + 0.5, py];
            let l0 = edge(v[1], v[2], p) * inv;
            let l1 = edge(v[2], v[0], p) * inv;
            let l2 = 1.0 - l0 - l1;
            if l0 >= 0.0 && l1 >= 0.0 && l2 >= 0.0 {
                f(y * w + x, [l0, l1, l2]);
            }
        }
    }
}

/// A vertex being clipped: camera coordinates and weights of the original triangle's corners.
#[derive(Clone, Copy)]
struct Clip {
    q: V3,
    b: [f32; 3],
}

/// Clips a triangle to `z >= near`: up to four vertices.
fn clip_near(t: [Clip; 3], near: f32, out: &mut [Clip; 4]) -> usize {
    let mut n = 0;
    for i in 0..3 {
        let (a, b) = (t[i], t[(i + 1) % 3]);
        let (ina, inb) = (a.q.z >= near, b.q.z >= near);
        if ina {
            out[n] = a;
            n += 1;
        }
        if ina != inb {
            let s = (near - a.q.z) / (b.q.z - a.q.z);
            out[n] = Clip {
                q: a.q + (b.q - a.q) * s,
                b: [0, 1, 2].map(|k| a.b[k] + (b.b[k] - a.b[k]) * s),
            };
            n += 1;
        }
    }
    n
}

/// Rasterises `mesh` (triangles whose material `keep` accepts) into a `w x h` G-buffer.
pub(crate) fn render(
    mesh: &Mesh,
    cam: &Pinhole,
    w: usize,
    h: usize,
    keep: impl Fn(u8) -> bool,
) -> GBuffer {
    let mut g = GBuffer {
        w,
        h,
        z: vec![f32::INFINITY; w * h],
        tri: vec![NONE; w * h],
        bary: vec![[0.0; 2]; w * h],
    };
    let inv = cam.world_from_camera.inverse();
    let q: Vec<V3> = mesh
        .pos
        .iter()
        .map(|p| inv.transform_point(&(*p).into()).coords)
        .collect();
    let corners = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut poly = [Clip {
        q: V3::zeros(),
        b: [0.0; 3],
    }; 4];
    for (t, (ids, &mat)) in mesh.tris.iter().zip(&mesh.mat).enumerate() {
        if !keep(mat) {
            continue;
        }
        let tri = [0, 1, 2].map(|k| Clip {
            q: q[ids[k] as usize],
            b: corners[k],
        });
        if tri.iter().all(|c| c.q.z < NEAR_MM) {
            continue;
        }
        let n = clip_near(tri, NEAR_MM, &mut poly);
        let screen = poly.map(|c| {
            let iz = 1.0 / c.q.z;
            (
                [cam.fx * c.q.x * iz + cam.cx, cam.fy * c.q.y * iz + cam.cy],
                iz,
            )
        });
        for k in 1..n.saturating_sub(1) {
            let ix = [0, k, k + 1];
            let v = ix.map(|i| screen[i].0);
            let iz = ix.map(|i| screen[i].1);
            let bz = ix.map(|i| poly[i].b.map(|b| b * screen[i].1));
            scan(v, w, h, |px, l| {
                let izp = l[0] * iz[0] + l[1] * iz[1] + l[2] * iz[2];
                let z = 1.0 / izp;
                if z < g.z[px] {
                    g.z[px] = z;
                    g.tri[px] = t as u32;
                    let b = |k: usize| (l[0] * bz[0][k] + l[1] * bz[1][k] + l[2] * bz[2][k]) * z;
                    g.bary[px] = [b(0), b(1)];
                }
            });
        }
    }
    g
}

/// A square orthographic depth map seen from a directional light.
#[derive(Clone, Debug)]
pub(crate) struct ShadowMap {
    /// Unit vectors of the map's rows and columns and its depth axis (along the light).
    axes: [V3; 3],
    centre: V3,
    half_mm: f32,
    n: usize,
    depth: Vec<f32>,
}

impl ShadowMap {
    /// Renders the depth of `mesh`'s casters (`cast` accepts their materials) along `to_light`
    /// (unit, from the surface toward the light) over a `2 half_mm` square about `centre`.
    pub fn new(
        mesh: &Mesh,
        to_light: V3,
        centre: V3,
        half_mm: f32,
        n: usize,
        cast: impl Fn(u8) -> bool,
    ) -> ShadowMap {
        let d = -to_light;
        let helper = if d.x.abs() < 0.9 { V3::x() } else { V3::y() };
        let a = d.cross(&helper).normalize();
        let b = d.cross(&a);
        let mut map = ShadowMap {
            axes: [a, b, d],
            centre,
            half_mm,
            n,
            depth: vec![f32::INFINITY; n * n],
        };
        let texel: Vec<[f32; 3]> = mesh.pos.iter().map(|p| map.to_map(p)).collect();
        for (ids, &mat) in mesh.tris.iter().zip(&mesh.mat) {
            if !cast(mat) {
                continue;
            }
            let t = ids.map(|i| texel[i as usize]);
            let depth = &mut map.depth;
            scan(t.map(|p| [p[0], p[1]]), n, n, |px, l| {
                let z = l[0] * t[0][2] + l[1] * t[1][2] + l[2] * t[2][2];
                if z < depth[px] {
                    depth[px] = z;
                }
            });
        }
        map
    }

    /// Map coordinates (texels) and depth along the light (mm) of a world point.
    fn to_map(&self, p: &V3) -> [f32; 3] {
        let r = p - self.centre;
        let s = self.n as f32 / (2.0 * self.half_mm);
        [
            (r.dot(&self.axes[0]) + self.half_mm) * s,
            (r.dot(&self.axes[1]) + self.half_mm) * s,
            r.dot(&self.axes[2]),
        ]
    }

    /// Size of a texel, mm.
    pub fn texel_mm(&self) -> f32 {
        2.0 * self.half_mm / self.n as f32
    }

    /// The share of the light reaching `p`: a `(2k+1)²` percentage-closer filter, `bias_mm`
    /// of slack. Outside the map: lit.
    pub fn lit(&self, p: &V3, bias_mm: f32, k: i32) -> f32 {
        let [u, v, z] = self.to_map(p);
        let (iu, iv) = (u.floor() as i32, v.floor() as i32);
        let n = self.n as i32;
        let (mut lit, mut all) = (0.0, 0.0);
        for dy in -k..=k {
            for dx in -k..=k {
                let (x, y) = (iu + dx, iv + dy);
                all += 1.0;
                if x < 0 || y < 0 || x >= n || y >= n {
                    lit += 1.0;
                    continue;
                }
                if z - bias_mm <= self.depth[(y * n + x) as usize] {
                    lit += 1.0;
                }
            }
        }
        lit / all
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh;
    use nalgebra::{Translation3, UnitQuaternion};

    fn tilted_camera() -> Pinhole {
        // 80 mm above the origin, looking down (+z) and tilted 35° about x.
        let rot = UnitQuaternion::from_euler_angles(0.6, 0.0, 0.0);
        let pos = rot * V3::new(0.0, 0.0, -80.0);
        Pinhole {
            world_from_camera: Isometry3::from_parts(Translation3::from(pos), rot),
            fx: 150.0,
            fy: 150.0,
            cx: 80.0,
            cy: 60.0,
        }
    }

    #[test]
    fn depth_and_weights_are_perspective_correct_and_the_near_plane_clips() {
        // One big quad at z = 10 (both triangles run behind the camera: clipped).
        let mut m = mesh::Mesh::default();
        let up = V3::new(0.0, 0.0, -1.0);
        let c = |x: f32, y: f32| (V3::new(x, y, 10.0), up, [0.0, 0.0]);
        m.sheet(
            &[
                vec![c(-500.0, -500.0), c(500.0, -500.0)],
                vec![c(-500.0, 500.0), c(500.0, 500.0)],
            ],
            false,
            0,
        );
        let cam = tilted_camera();
        let g = render(&m, &cam, 160, 120, |_| true);
        let mut checked = 0;
        for y in (0..120).step_by(7) {
            for x in (0..160).step_by(7) {
                let i = y * 160 + x;
                let (u, v) = (x as f32 + 0.5, y as f32 + 0.5);
                // The ray's crossing of the plane, exactly.
                let o = cam.world_from_camera.translation.vector;
                let dir = cam.unproject(u, v, 1.0) - o;
                let t = (10.0 - o.z) / dir.z;
                if t <= 0.0 {
                    assert_eq!(g.tri[i], NONE);
                    continue;
                }
                assert_ne!(g.tri[i], NONE, "({x}, {y})");
                assert!(
                    (g.z[i] - t).abs() < 1e-3 * t,
                    "({x}, {y}): {} vs {t}",
                    g.z[i]
                );
                // The weights give back the same point.
                let [a, b, c] = m.tris[g.tri[i] as usize].map(|k| m.pos[k as usize]);
                let [w0, w1] = g.bary[i];
                let p = a * w0 + b * w1 + c * (1.0 - w0 - w1);
                assert!((p - (o + dir * t)).norm() < 1e-2 * t.max(1.0), "({x}, {y})");
                checked += 1;
            }
        }
        assert!(checked > 300);
    }

    #[test]
    fn a_ball_shadows_the_floor_below_it() {
        let mut m = mesh::Mesh::default();
        mesh::ball(&mut m, V3::new(0.0, 0.0, -10.0), 5.0, 1);
        let map = ShadowMap::new(&m, V3::new(0.0, 0.0, -1.0), V3::zeros(), 40.0, 256, |_| {
            true
        });
        assert_eq!(map.lit(&V3::new(0.0, 0.0, 0.0), 0.3, 1), 0.0);
        assert_eq!(map.lit(&V3::new(12.0, 0.0, 0.0), 0.3, 1), 1.0);
        // The ball's own top is lit.
        assert_eq!(map.lit(&V3::new(0.0, 0.0, -15.0), 0.3, 0), 1.0);
    }
}
