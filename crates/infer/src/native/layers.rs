//! The layers of the native engine on NHWC f32 activations: convolution with batch norm
//! folded in (im2col + one GEMM + a fused bias/residual/ReLU epilogue), 3x3/2 max-pool,
//! global average pool and the linear heads.

use super::amx;

/// The GEMM kernel a convolution runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kernel {
    /// Intel AMX tiles on bf16 inputs with f32 accumulation (Sapphire Rapids and later).
    AmxBf16,
    /// Portable f32 loops: exact to the training-time model, slow.
    F32,
}

impl Kernel {
    /// The AMX kernel when this CPU and OS run it, else the portable one.
    pub fn best() -> Kernel {
        if amx::available() {
            Kernel::AmxBf16
        } else {
            Kernel::F32
        }
    }

    /// Whether the kernel runs on this machine.
    pub fn is_available(self) -> bool {
        match self {
            Kernel::AmxBf16 => amx::available(),
            Kernel::F32 => true,
        }
    }

    /// Stable lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::AmxBf16 => "amx-bf16",
            Kernel::F32 => "f32",
        }
    }
}

/// An activation map: `h × w × c`, channels fastest (NHWC without the batch), in f32 and,
/// for the AMX kernel, the same values rounded to bf16 (what the next convolution reads).
#[derive(Debug, Clone, Default)]
pub(crate) struct Act {
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub data: Vec<f32>,
    pub data16: Vec<u16>,
}

impl Act {
    /// Sets the shape, reusing the buffers (contents are to be overwritten).
    pub fn reshape(&mut self, h: usize, w: usize, c: usize, with16: bool) {
        (self.h, self.w, self.c) = (h, w, c);
        self.data.resize(h * w * c, 0.0);
        self.data16.resize(if with16 { h * w * c } else { 0 }, 0);
    }

    /// Refreshes `data16` from `data`.
    pub fn fill16(&mut self) {
        self.data16.resize(self.data.len(), 0);
        for (d, &s) in self.data16.iter_mut().zip(&self.data) {
            *d = amx::bf16(s);
        }
    }
}

/// Buffers one stream reuses from layer to layer and frame to frame.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    a16: Vec<u16>,
    a32: Vec<f32>,
    c: Vec<f32>,
}

/// A convolution with its batch norm folded in: `y = W' * x + b'`, with
/// `W'[o] = W[o] · γ[o] / √(σ²[o] + ε)` and `b'[o] = β[o] − μ[o] · γ[o] / √(σ²[o] + ε)`.
#[derive(Debug, Clone)]
pub(crate) struct Conv {
    pub cin: usize,
    pub cout: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
    /// `[kernel·kernel·cin][cout]`, row index `(ky·kernel + kx)·cin + c`.
    weights: Vec<f32>,
    bias: Vec<f32>,
    /// The weights in [`amx::pack_b`]'s layout, padded to `kp × np`.
    packed: Vec<u16>,
}

/// Output pixels below which a convolution is not split over threads.
const MIN_ROWS_TO_SPLIT: usize = 512;

fn round_up(x: usize, to: usize) -> usize {
    x.div_ceil(to) * to
}

impl Conv {
    /// Builds the layer from PyTorch/Burn-layout weights `[cout][cin][k][k]` and the batch
    /// norm's `(γ, β, μ, σ², ε)`.
    #[allow(clippy::too_many_arguments)]
    pub fn folded(
        weight: &[f32],
        [cout, cin, kernel]: [usize; 3],
        stride: usize,
        pad: usize,
        gamma: &[f32],
        beta: &[f32],
        mean: &[f32],
        var: &[f32],
        epsilon: f64,
        pack_amx: bool,
    ) -> Conv {
        let kdim = kernel * kernel * cin;
        let mut weights = vec![0.0f32; kdim * cout];
        let mut bias = vec![0.0f32; cout];
        for o in 0..cout {
            let scale = (f64::from(gamma[o]) / (f64::from(var[o]) + epsilon).sqrt()) as f32;
            bias[o] = beta[o] - mean[o] * scale;
            for c in 0..cin {
                for ky in 0..kernel {
                    for kx in 0..kernel {
                        let src = ((o * cin + c) * kernel + ky) * kernel + kx;
                        let row = (ky * kernel + kx) * cin + c;
                        weights[row * cout + o] = weight[src] * scale;
                    }
                }
            }
        }
        let packed = if pack_amx {
            amx::pack_b(&weights, kdim, cout, round_up(kdim, 32), round_up(cout, 32))
        } else {
            Vec::new()
        };
        Conv {
            cin,
            cout,
            kernel,
            stride,
            pad,
            weights,
            bias,
            packed,
        }
    }

    fn out_size(&self, size: usize) -> usize {
        (size + 2 * self.pad - self.kernel) / self.stride + 1
    }

    /// `out = relu?(conv(x) + residual?)`, the output rows split over `threads` threads,
    /// each running im2col, the GEMM and the epilogue on its own rows.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        x: &Act,
        residual: Option<&Act>,
        relu: bool,
        kernel: Kernel,
        threads: usize,
        scratch: &mut Scratch,
        out: &mut Act,
    ) {
        let amx = kernel == Kernel::AmxBf16 && !self.packed.is_empty();
        let (ho, wo) = (self.out_size(x.h), self.out_size(x.w));
        let (m, kdim, n) = (ho * wo, self.kernel * self.kernel * self.cin, self.cout);
        let (kp, np) = if amx {
            (round_up(kdim, 32), round_up(n, 32))
        } else {
            (kdim, n)
        };
        let mp = if amx { round_up(m, 32) } else { m };
        out.reshape(ho, wo, n, amx);
        // Rows per thread: a multiple of the 32-row AMX block. Small outputs (stages 3-4)
        // stay on one thread: a thread start costs more than their share of the work.
        let threads = if m >= MIN_ROWS_TO_SPLIT {
            threads.max(1)
        } else {
            1
        };
        let per = round_up(m.div_ceil(threads), 32).max(32);
        let a_len = if amx { mp * kp } else { m * kp };
        if amx {
            scratch.a16.resize(a_len, 0);
        } else {
            scratch.a32.resize(a_len, 0.0);
        }
        scratch.c.resize(mp * np, 0.0);
        let geometry = Rows { wo, kp };
        let mut jobs = Vec::new();
        {
            let mut a16 = scratch.a16.as_mut_slice();
            let mut a32 = scratch.a32.as_mut_slice();
            let mut c = scratch.c.as_mut_slice();
            let mut o = out.data.as_mut_slice();
            let mut o16 = out.data16.as_mut_slice();
            let mut r0 = 0;
            while r0 < m {
                let rows = per.min(m - r0);
                let padded = if amx { round_up(rows, 32) } else { rows };
                let (a16_part, a16_rest) = a16.split_at_mut(if amx { padded * kp } else { 0 });
                let (a32_part, a32_rest) = a32.split_at_mut(if amx { 0 } else { rows * kp });
                let (c_part, c_rest) = c.split_at_mut(padded * np);
                let (o_part, o_rest) = o.split_at_mut(rows * n);
                let (o16_part, o16_rest) = o16.split_at_mut(if amx { rows * n } else { 0 });
                jobs.push((r0, rows, a16_part, a32_part, c_part, o_part, o16_part));
                (a16, a32, c, o, o16) = (a16_rest, a32_rest, c_rest, o_rest, o16_rest);
                r0 += rows;
            }
        }
        let run = |(r0, rows, a16, a32, c, o, o16): Job<'_>| {
            if amx {
                self.im2col(x, &x.data16, &geometry, r0, rows, a16);
                if !amx::gemm_rows(a16, &self.packed, c, kp, np) {
                    // Not reachable: AMX availability was checked when the model was built.
                    c.fill(f32::NAN);
                }
            } else {
                self.im2col(x, &x.data, &geometry, r0, rows, a32);
                c.fill(0.0);
                gemm_f32(a32, &self.weights, c, kp, np);
            }
            self.epilogue(c, np, r0, rows, residual, relu, o, o16);
        };
        let run = &run;
        let mut jobs = jobs.into_iter();
        let first = jobs.next();
        std::thread::scope(|s| {
            for job in jobs {
                s.spawn(move || run(job));
            }
            if let Some(job) = first {
                run(job);
            }
        });
    }

    /// `out[r] = relu?(c[r] + bias + residual[r])` for the chunk's rows, and its bf16 copy.
    #[allow(clippy::too_many_arguments)]
    fn epilogue(
        &self,
        c: &[f32],
        np: usize,
        r0: usize,
        rows: usize,
        residual: Option<&Act>,
        relu: bool,
        out: &mut [f32],
        out16: &mut [u16],
    ) {
        let n = self.cout;
        for row in 0..rows {
            let dst = &mut out[row * n..(row + 1) * n];
            let src = &c[row * np..row * np + n];
            for ((d, &v), &b) in dst.iter_mut().zip(src).zip(&self.bias) {
                *d = v + b;
            }
            if let Some(res) = residual {
                let res = &res.data[(r0 + row) * n..(r0 + row + 1) * n];
                for (d, &r) in dst.iter_mut().zip(res) {
                    *d += r;
                }
            }
            if relu {
                for d in dst.iter_mut() {
                    *d = d.max(0.0);
                }
            }
            if !out16.is_empty() {
                for (d16, &d) in out16[row * n..(row + 1) * n].iter_mut().zip(dst.iter()) {
                    *d16 = amx::bf16(d);
                }
            }
        }
    }

    /// The patch rows `r0..r0+rows` of `src` (the input's f32 or bf16 values) into `a` (row
    /// stride `kp`), every element written: out-of-image taps, K padding and the padding rows
    /// after `rows` (up to the 32-row AMX block) are zeros.
    fn im2col<T: Copy + Default>(
        &self,
        x: &Act,
        src: &[T],
        g: &Rows,
        r0: usize,
        rows: usize,
        a: &mut [T],
    ) {
        let (k, cin, zero) = (self.kernel, self.cin, T::default());
        for (i, row) in a.chunks_exact_mut(g.kp).enumerate() {
            if i >= rows {
                row.fill(zero);
                continue;
            }
            let (oy, ox) = ((r0 + i) / g.wo, (r0 + i) % g.wo);
            for ky in 0..k {
                let iy = (oy * self.stride + ky) as isize - self.pad as isize;
                for kx in 0..k {
                    let ix = (ox * self.stride + kx) as isize - self.pad as isize;
                    let dst = &mut row[(ky * k + kx) * cin..(ky * k + kx + 1) * cin];
                    if iy < 0 || iy >= x.h as isize || ix < 0 || ix >= x.w as isize {
                        dst.fill(zero);
                    } else {
                        let at = (iy as usize * x.w + ix as usize) * cin;
                        dst.copy_from_slice(&src[at..at + cin]);
                    }
                }
            }
            row[k * k * cin..].fill(zero);
        }
    }
}

/// Output geometry of one convolution call: output width, patch-row stride.
struct Rows {
    wo: usize,
    kp: usize,
}

/// One thread's share of a convolution: first row, rows, and its slices of the buffers.
type Job<'a> = (
    usize,
    usize,
    &'a mut [u16],
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [u16],
);

/// `c (rows × n) = a (rows × k) · w (k × n)`, row by row; zero activations (after ReLU,
/// often half of them) are skipped.
fn gemm_f32(a: &[f32], w: &[f32], c: &mut [f32], k: usize, n: usize) {
    for (row, out) in c.chunks_exact_mut(n).enumerate() {
        let a = &a[row * k..(row + 1) * k];
        for (t, &v) in a.iter().enumerate() {
            if v != 0.0 {
                for (o, &wv) in out.iter_mut().zip(&w[t * n..(t + 1) * n]) {
                    *o += v * wv;
                }
            }
        }
    }
}

/// 3x3 stride-2 max-pool with one pixel of (−∞) padding.
pub(crate) fn max_pool_3x3_s2(x: &Act) -> Act {
    let (ho, wo) = ((x.h + 2 - 3) / 2 + 1, (x.w + 2 - 3) / 2 + 1);
    let c = x.c;
    let mut out = Act {
        h: ho,
        w: wo,
        c,
        data: vec![f32::NEG_INFINITY; ho * wo * c],
        data16: Vec::new(),
    };
    for oy in 0..ho {
        for ox in 0..wo {
            let dst = &mut out.data[(oy * wo + ox) * c..(oy * wo + ox + 1) * c];
            for ky in 0..3 {
                let iy = (oy * 2 + ky) as isize - 1;
                if iy < 0 || iy >= x.h as isize {
                    continue;
                }
                for kx in 0..3 {
                    let ix = (ox * 2 + kx) as isize - 1;
                    if ix < 0 || ix >= x.w as isize {
                        continue;
                    }
                    let src = (iy as usize * x.w + ix as usize) * c;
                    for (d, &s) in dst.iter_mut().zip(&x.data[src..src + c]) {
                        *d = d.max(s);
                    }
                }
            }
        }
    }
    out
}

/// Mean over all pixels: `[c]`.
pub(crate) fn global_avg_pool(x: &Act) -> Vec<f32> {
    let mut sum = vec![0.0f64; x.c];
    for px in x.data.chunks_exact(x.c.max(1)) {
        for (s, &v) in sum.iter_mut().zip(px) {
            *s += f64::from(v);
        }
    }
    let n = (x.h * x.w).max(1) as f64;
    sum.into_iter().map(|s| (s / n) as f32).collect()
}

/// A fully connected layer, Burn's layout: `weight [inputs][outputs]`, `bias [outputs]`.
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Dense {
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut out = self.bias.clone();
        for (i, &v) in x.iter().enumerate().take(self.inputs) {
            for (o, &w) in out
                .iter_mut()
                .zip(&self.weight[i * self.outputs..(i + 1) * self.outputs])
            {
                *o += v * w;
            }
        }
        out
    }
}

/// Log-softmax, stable.
pub(crate) fn log_softmax(x: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = x.iter().map(|v| (v - max).exp()).sum();
    let log = max + sum.ln();
    x.iter_mut().for_each(|v| *v -= log);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_pool_of_a_ramp_by_hand() {
        // 4x4 single channel, value = y·4 + x; output 2x2: windows centred on (0,0), (0,2)...
        let x = Act {
            h: 4,
            w: 4,
            c: 1,
            data: (0..16).map(|v| v as f32).collect(),
            data16: Vec::new(),
        };
        let y = max_pool_3x3_s2(&x);
        assert_eq!((y.h, y.w), (2, 2));
        assert_eq!(y.data, vec![5.0, 7.0, 13.0, 15.0]);
    }

    #[test]
    fn folded_3x3_conv_by_hand() {
        // One input channel, one output, weights all 1, γ = 2, σ² = 1 − ε, μ = 1, β = 0.5:
        // y = 2·(Σ window) − 2 + 0.5. Centre pixel of a 3x3 image of ones: 2·9 − 1.5.
        let eps = 1e-5;
        let conv = Conv::folded(
            &[1.0; 9],
            [1, 1, 3],
            1,
            1,
            &[2.0],
            &[0.5],
            &[1.0],
            &[1.0 - eps as f32],
            eps,
            false,
        );
        let x = Act {
            h: 3,
            w: 3,
            c: 1,
            data: vec![1.0; 9],
            data16: Vec::new(),
        };
        let mut y = Act::default();
        conv.forward(
            &x,
            None,
            false,
            Kernel::F32,
            2,
            &mut Scratch::default(),
            &mut y,
        );
        assert!((y.data[4] - 16.5).abs() < 1e-4, "{}", y.data[4]);
        // Corner: 4 taps inside the image.
        assert!((y.data[0] - 6.5).abs() < 1e-4, "{}", y.data[0]);
    }
}
