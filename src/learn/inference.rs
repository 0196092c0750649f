//! The learned model's networks on the CPU in f32, for what the validator and the planner run:
//! many rows (10^4 samples of 30 steps) through small layers (width 64 in the committed model).
//!
//! Why not libtorch there: it runs a network one whole-batch operation at a time, so every
//! layer's product, its bias and its ELU are separate passes over a `[rows, width]` array in
//! memory, and at width 64 those element-wise passes, not the products, take most of the time
//! (`laplass bench sampler` measured 8-12 % of the machine's matmul rate). Here a cache-sized
//! block of rows goes through every layer of every step before the next block starts, the bias
//! and ELU applied to each product while it is still in cache, the blocks spread over all cores
//! with rayon and the products done by `matrixmultiply`'s sgemm, one thread per block. The
//! weights are copied from the tch networks once, at load; tch stays for training and for a GPU.
//!
//! With this path the validator and the planner make no libtorch calls, so libtorch's OpenMP
//! pool sleeps while rayon's works and the two never compete for the cores; libtorch keeps its
//! thread count for training and the tch backend.
//!
//! A row's result depends only on its own inputs (a product sums each output in the same order
//! whatever the block), so a sampled row does not depend on the batch it is in.

use rayon::prelude::*;

use super::networks::{self, AccurateNetworks, LOGVAR_RANGE};

/// One dense layer, `y = x W^T + b`, with `W^T` stored `[inputs][outputs]` row-major.
#[derive(Debug, Clone)]
struct Layer {
    wt: Vec<f32>,
    b: Vec<f32>,
    inputs: usize,
    outputs: usize,
}

impl Layer {
    /// `y = x W^T + b` for `rows` rows of `x`, then ELU when `elu`: bias and activation in the
    /// one pass over the product, while it is in cache.
    fn apply(&self, x: &[f32], rows: usize, y: &mut [f32], elu: bool) {
        let (k, n) = (self.inputs, self.outputs);
        let (x, y) = (&x[..rows * k], &mut y[..rows * n]);
        // SAFETY: `x` is `rows x k`, `wt` is `k x n` and `y` is `rows x n`, all row-major
        // (checked by the slicing above and by construction of `wt`), and `y` does not alias
        // either operand; with beta = 0 sgemm writes `y` without reading it.
        unsafe {
            matrixmultiply::sgemm(
                rows,
                k,
                n,
                1.0,
                x.as_ptr(),
                k as isize,
                1,
                self.wt.as_ptr(),
                n as isize,
                1,
                0.0,
                y.as_mut_ptr(),
                n as isize,
                1,
            );
        }
        if elu {
            bias_elu(y, &self.b);
        } else {
            for row in y.chunks_exact_mut(n) {
                row.iter_mut().zip(&self.b).for_each(|(v, &b)| *v += b);
            }
        }
    }
}

/// `y = elu(y + b)` for each row of `y`, with AVX2 and FMA where the CPU has them: the build
/// targets baseline x86-64 (SSE2), and at width 64 this pass would otherwise take as long as
/// the product before it.
fn bias_elu(y: &mut [f32], b: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for (checked just above).
        unsafe { bias_elu_avx2_fma(y, b) };
        return;
    }
    bias_elu_rows::<false>(y, b);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn bias_elu_avx2_fma(y: &mut [f32], b: &[f32]) {
    bias_elu_rows::<true>(y, b);
}

#[inline(always)]
fn bias_elu_rows<const FMA: bool>(y: &mut [f32], b: &[f32]) {
    for row in y.chunks_exact_mut(b.len()) {
        row.iter_mut().zip(b).for_each(|(v, &b)| *v = elu_f32::<FMA>(*v + b));
    }
}

/// `a * b + c`, fused where `FMA` says the CPU has it (`mul_add` is a library call otherwise).
#[inline(always)]
fn mul_add<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// ELU, `x` for `x > 0` and `e^x - 1` otherwise (NaN stays NaN), branch-free so that the loop
/// over a row vectorises (`f32::exp_m1` is a library call per element, slower than the product
/// at width 64).
#[inline(always)]
fn elu_f32<const FMA: bool>(x: f32) -> f32 {
    let e = exp_nonpositive::<FMA>(x.min(0.0)) - 1.0;
    if x > 0.0 || x.is_nan() {
        x
    } else {
        e
    }
}

/// `e^x` for `x <= 0` (Cephes' single-precision polynomial after a reduction by `ln 2`),
/// within about 2 ulp; below -80 it returns about `e^-80` (`e^x - 1` is -1 in f32 from -17
/// on). Why -80 and not the f32 limit of -87: the result there would pass through subnormal
/// floats, which this CPU computes in microcode about a hundred times slower, and inputs far
/// outside the training data (the planner encodes the environment's corners) reach them in
/// every unit of a layer. `e^x - 1` computed from it loses relative accuracy near 0 but keeps
/// an absolute error under 1e-7, the rounding of the layer's other, order-one, outputs.
#[inline(always)]
fn exp_nonpositive<const FMA: bool>(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // adding 1.5 * 2^23 rounds to an integer, which then sits in the low mantissa bits
    const ROUND: f32 = 12_582_912.0;
    let x = x.max(-80.0);
    let shifted = mul_add::<FMA>(x, LOG2E, ROUND);
    let n = shifted - ROUND;
    // ln 2 split so that n * LN2_HI is exact
    let r = mul_add::<FMA>(n, 2.121_944_4e-4, mul_add::<FMA>(n, -0.693_359_4, x));
    let mut p = 1.987_569_1e-4_f32;
    for c in [1.398_199_9e-3, 8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 0.5] {
        p = mul_add::<FMA>(p, r, c);
    }
    let p = mul_add::<FMA>(p, r * r, r) + 1.0;
    let k = shifted.to_bits() as i32 - ROUND.to_bits() as i32;
    p * f32::from_bits(((k + 127) << 23) as u32)
}

/// A fully connected network as [`networks::Mlp`]: ELU between layers, linear output.
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    layers: Vec<Layer>,
}

/// Two buffers for a block's hidden activations, reused from layer to layer and block to block.
#[derive(Debug, Default)]
struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
}

impl Mlp {
    fn from_tch(m: &networks::Mlp) -> Mlp {
        let layers = m
            .weights()
            .into_iter()
            .map(|(w, b)| {
                let (outputs, inputs) = (b.len(), w.len() / b.len().max(1));
                let wt = (0..inputs * outputs).map(|i| w[(i % outputs) * inputs + i / outputs]).collect();
                Layer { wt, b, inputs, outputs }
            })
            .collect();
        Mlp { layers }
    }

    /// The same network computing only the outputs `range`.
    fn outputs_of(&self, range: std::ops::Range<usize>) -> Mlp {
        let mut m = self.clone();
        let last = m.layers.last_mut().expect("at least one layer");
        last.wt = last.wt.chunks_exact(last.outputs).flat_map(|r| r[range.clone()].iter().copied()).collect();
        last.b = last.b[range.clone()].to_vec();
        last.outputs = range.len();
        m
    }

    pub(crate) fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    pub(crate) fn outputs(&self) -> usize {
        self.layers.last().expect("at least one layer").outputs
    }

    fn widest(&self) -> usize {
        self.layers.iter().map(|l| l.outputs).max().unwrap_or(0)
    }

    /// Rows per block: 512 up to width 512, fewer for wider layers so that a block's
    /// activation stays about 1 MiB. sgemm packs the weights afresh for every block, and with
    /// fewer rows that packing shows: at width 500 a 64-row block spent a quarter of its time
    /// packing and ran 20 % slower than a 512-row one; at width 64, 256 to 2048 rows ran alike
    /// (one thread on the 2-core Zen 3 measured).
    fn block_rows(&self) -> usize {
        (262_144 / self.widest().max(1)).clamp(64, 512)
    }

    /// `out = f(x)` for `rows` rows of `x` (`[rows][inputs]`, `out` `[rows][outputs]`).
    fn forward_block(&self, x: &[f32], rows: usize, out: &mut [f32], s: &mut Scratch) {
        let (last, hidden) = self.layers.split_last().expect("at least one layer");
        let need = rows * self.widest();
        for v in [&mut s.a, &mut s.b] {
            if v.len() < need {
                v.resize(need, 0.0);
            }
        }
        let (mut src, mut dst) = (&mut s.a, &mut s.b);
        for (i, l) in hidden.iter().enumerate() {
            l.apply(if i == 0 { x } else { &src[..] }, rows, &mut dst[..], true);
            std::mem::swap(&mut src, &mut dst);
        }
        last.apply(if hidden.is_empty() { x } else { &src[..] }, rows, out, false);
    }

    /// `f(x)` for every row of `x`, in blocks on all cores.
    pub(crate) fn forward(&self, x: &[f32]) -> Vec<f32> {
        let (k, n) = (self.inputs(), self.outputs());
        let rows = x.len() / k;
        let mut out = vec![0f32; rows * n];
        let block = self.block_rows();
        for_each_block(&mut out, block * n, 1, Scratch::default, |s, i, y| {
            let rows = y.len() / n;
            self.forward_block(&x[i * block * k..][..rows * k], rows, y, s)
        });
        out
    }
}

/// Calls with less work than this many passes of a block through a network run on the
/// calling thread.
const MIN_PARALLEL_PASSES: usize = 8;

/// `f(state, i, chunk)` for the `i`-th chunk of `len` entries of `out`, each task with its own
/// `state`, where each chunk is `passes` passes of a block through a network: on all cores,
/// or on the calling thread for less work than [`MIN_PARALLEL_PASSES`]. Why: the planner
/// makes hundreds of calls of a few blocks through one network per plan (about 1 ms of work
/// each at most), where waking the pool's workers (on a busy machine, waiting for a time
/// slice) can cost as much as the work. A sampled block goes through every step, so the
/// validator's screening pass of 2000 samples (4 blocks of 30 steps) is spread too: counted
/// in blocks it ran on one core.
fn for_each_block<T: Send, S>(
    out: &mut [T],
    len: usize,
    passes: usize,
    init: impl Fn() -> S + Sync + Send,
    f: impl Fn(&mut S, usize, &mut [T]) + Sync + Send,
) {
    if out.is_empty() {
    } else if out.len().div_ceil(len) * passes < MIN_PARALLEL_PASSES {
        let mut state = init();
        out.chunks_mut(len).enumerate().for_each(|(i, c)| f(&mut state, i, c));
    } else {
        out.par_chunks_mut(len).enumerate().for_each_init(init, |s, (i, c)| f(s, i, c));
    }
}

/// Turns an encoder's `[mu, logvar]` rows (`2 d` wide) into `[mu, sigma]`, logvar clamped as
/// [`networks::Vae::encode`] does: once per encoding rather than once per draw.
fn to_sigma(encoded: &mut [f32], d: usize) {
    for row in encoded.chunks_exact_mut(2 * d) {
        for v in &mut row[d..] {
            *v = (v.clamp(LOGVAR_RANGE.0 as f32, LOGVAR_RANGE.1 as f32) * 0.5).exp();
        }
    }
}

/// `z = mu + sigma * eps * scale` from a `[mu, sigma]` row, in the order tch computes it.
fn reparameterise(mu_sigma: &[f32], eps: &[f32], scale: f32, z: &mut [f32]) {
    let (mu, sigma) = mu_sigma.split_at(z.len());
    for (((z, &m), &s), &e) in z.iter_mut().zip(mu).zip(sigma).zip(eps) {
        *z = m + s * e * scale;
    }
}

/// What a sampled rollout needs besides the networks (see
/// [`LearnedModel::sample_positions`](super::model::LearnedModel::sample_positions)).
pub(crate) struct SampleSpec<'a, F> {
    /// Normalised start states, `[rows][state_dim]`.
    pub x0: &'a [f32],
    /// Normalised controls, `[rows][steps][4]`, or `[steps][4]` shared by every row.
    pub controls: &'a [f32],
    pub shared_controls: bool,
    pub steps: usize,
    /// Fills row `r`'s standard normal draws: `nz` for the start latent, then `steps * nu`
    /// for the control latents.
    pub draws: F,
    pub noise_scale: f32,
    /// Normalisation of the three state channels decoded (see
    /// [`Kinematics::channels`](super::kinematics::Kinematics::channels)).
    pub channel_mean: [f32; 3],
    pub channel_std: [f32; 3],
}

/// The accurate model's networks ([`AccurateNetworks`]) for the CPU.
#[derive(Debug, Clone)]
pub(crate) struct Accurate {
    pub state_encoder: Mlp,
    pub state_decoder: Mlp,
    /// The state decoder's outputs of the kinematics' channels only: all a sampled rollout
    /// keeps.
    channel_decoder: Mlp,
    pub control_encoder: Mlp,
    pub control_decoder: Mlp,
    /// `g` of the residual step `z' = z + g([z, z_u])`.
    dynamics: Mlp,
    nz: usize,
    nu: usize,
}

impl Accurate {
    /// The CPU copy of `n`, its sampled rollouts decoding the state channels
    /// `channels..channels + 3` (consecutive).
    pub(crate) fn from_tch(n: &AccurateNetworks, channels: [usize; 3]) -> Accurate {
        let state_decoder = Mlp::from_tch(n.state.decoder());
        let dynamics = Mlp::from_tch(n.dynamics.g());
        let nz = dynamics.outputs();
        Accurate {
            state_encoder: Mlp::from_tch(n.state.encoder()),
            channel_decoder: state_decoder.outputs_of(channels[0]..channels[0] + 3),
            state_decoder,
            control_encoder: Mlp::from_tch(n.control.encoder()),
            control_decoder: Mlp::from_tch(n.control.decoder()),
            nu: dynamics.inputs() - nz,
            dynamics,
            nz,
        }
    }

    /// One residual step for each row of latent states `z` (`[rows][nz]`) and latent controls
    /// `zu` (`[rows][nu]`).
    pub(crate) fn steps(&self, z: &[f32], zu: &[f32]) -> Vec<f32> {
        let (nz, nu) = (self.nz, self.nu);
        let input: Vec<f32> =
            z.chunks_exact(nz).zip(zu.chunks_exact(nu)).flat_map(|(a, b)| a.iter().chain(b)).copied().collect();
        let mut next = self.dynamics.forward(&input);
        next.iter_mut().zip(z).for_each(|(n, &z)| *n += z);
        next
    }

    /// The mean rollout of one start latent `z0` through latent controls `zu` (`[steps][nu]`):
    /// `[steps + 1][nz]`, the start first.
    pub(crate) fn mean_rollout(&self, z0: &[f32], zu: &[f32]) -> Vec<f32> {
        let mut z = z0.to_vec();
        for u in zu.chunks_exact(self.nu) {
            let next = self.steps(&z[z.len() - self.nz..], u);
            z.extend(next);
        }
        z
    }

    /// Sampled rollouts' decoded channels (physical units), `[rows][steps + 1][3]` (see
    /// [`SampleSpec`]).
    pub(crate) fn sample_channels<F: Fn(usize, &mut [f32]) + Sync>(&self, spec: &SampleSpec<'_, F>) -> Vec<f64> {
        let (nz, nu, steps) = (self.nz, self.nu, spec.steps);
        let dx = self.state_encoder.inputs();
        let rows = spec.x0.len() / dx;
        // control latents' [mu, logvar], encoded once for all rows (whole batch, all cores)
        let mut encoded_u = self.control_encoder.forward(spec.controls);
        to_sigma(&mut encoded_u, nu);
        let per_row = nz + steps * nu;
        let out_row = (steps + 1) * 3;
        let block = self.dynamics.block_rows().min(self.channel_decoder.block_rows());
        let mut out = vec![0f64; rows * out_row];
        for_each_block(&mut out, block * out_row, steps.max(1), BlockBuffers::default, |b, i, out| {
            let r0 = i * block;
            let n = out.len() / out_row;
            b.eps.resize(n * per_row, 0.0);
            for (r, eps) in b.eps.chunks_exact_mut(per_row).enumerate() {
                (spec.draws)(r0 + r, eps);
            }
            // start latents
            b.encoded.resize(n * 2 * nz, 0.0);
            self.state_encoder.forward_block(&spec.x0[r0 * dx..(r0 + n) * dx], n, &mut b.encoded, &mut b.scratch);
            to_sigma(&mut b.encoded, nz);
            b.z.resize(n * nz, 0.0);
            for r in 0..n {
                let eps = &b.eps[r * per_row..][..nz];
                reparameterise(&b.encoded[r * 2 * nz..][..2 * nz], eps, spec.noise_scale, &mut b.z[r * nz..][..nz]);
            }
            b.channels.resize(n * 3, 0.0);
            self.channels(b, out, 0, spec);
            b.input.resize(n * (nz + nu), 0.0);
            b.g.resize(n * nz, 0.0);
            for k in 0..steps {
                for r in 0..n {
                    let eps = &b.eps[r * per_row + nz + k * nu..][..nu];
                    let u = if spec.shared_controls { k } else { (r0 + r) * steps + k };
                    let input = &mut b.input[r * (nz + nu)..][..nz + nu];
                    input[..nz].copy_from_slice(&b.z[r * nz..][..nz]);
                    reparameterise(&encoded_u[u * 2 * nu..][..2 * nu], eps, spec.noise_scale, &mut input[nz..]);
                }
                self.dynamics.forward_block(&b.input, n, &mut b.g, &mut b.scratch);
                b.z.iter_mut().zip(&b.g).for_each(|(z, &g)| *z += g);
                self.channels(b, out, k + 1, spec);
            }
        });
        out
    }

    /// Decodes the block's latents `b.z` into the channels of step `k` of `out`.
    fn channels<F>(&self, b: &mut BlockBuffers, out: &mut [f64], k: usize, spec: &SampleSpec<'_, F>) {
        let n = b.z.len() / self.nz;
        self.channel_decoder.forward_block(&b.z, n, &mut b.channels, &mut b.scratch);
        let out_row = (spec.steps + 1) * 3;
        for (p, o) in b.channels.chunks_exact(3).zip(out.chunks_exact_mut(out_row)) {
            for c in 0..3 {
                o[k * 3 + c] = f64::from(p[c] * spec.channel_std[c] + spec.channel_mean[c]);
            }
        }
    }
}

/// One block's working arrays in [`Accurate::sample_positions`].
#[derive(Debug, Default)]
struct BlockBuffers {
    eps: Vec<f32>,
    encoded: Vec<f32>,
    z: Vec<f32>,
    input: Vec<f32>,
    g: Vec<f32>,
    channels: Vec<f32>,
    scratch: Scratch,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elu_matches_the_library_to_float_rounding() {
        let xs: Vec<f32> = (-200_000..=20_000).map(|i| i as f32 * 5e-4).chain([-1e4, f32::NEG_INFINITY]).collect();
        let want: Vec<f32> = xs.iter().map(|&x| if x > 0.0 { x } else { x.exp_m1() }).collect();
        let unfused: Vec<f32> = xs.iter().map(|&x| elu_f32::<false>(x)).collect();
        let mut dispatched = xs.clone();
        bias_elu(&mut dispatched, &[0.0]);
        for got in [unfused, dispatched] {
            let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(worst < 2e-7, "largest difference {worst}");
        }
        assert!(elu_f32::<false>(f32::NAN).is_nan());
        // never a subnormal on the way, however negative the input
        assert!((0..2000).map(|i| -0.1 * i as f32).chain([-1e30]).all(|x| exp_nonpositive::<false>(x).is_normal()));
    }
}
