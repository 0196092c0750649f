//! The learned model's networks on the CPU in f32, for what the validator and the planner run:
//! many rows (10^4 samples of 30 steps) through small layers (width 64 in the committed model).
//!
//! Why not libtorch there: it runs a network one whole-batch operation at a time, so every
//! layer's product, its bias and its ELU are separate passes over a `[rows, width]` array in
//! memory, and at width 64 those element-wise passes, not the products, take most of the time
//! (`laplass bench sampler` measured 8-12 % of the machine's matmul rate). Here a cache-sized
//! block of rows goes through every layer of every step before the next block starts, the bias
//! and ELU applied to each product while it is still in registers ([`dense`]), the blocks
//! spread over all cores with rayon, one thread per block. The weights are copied from the tch
//! networks once, at load, and packed for the products; tch stays for training and for a GPU.
//!
//! With this path the validator and the planner make no libtorch calls, so libtorch's OpenMP
//! pool sleeps while rayon's works and the two never compete for the cores; libtorch keeps its
//! thread count for training and the tch backend.
//!
//! A row's result depends only on its own inputs (a product sums each output in the same order
//! whatever the block), so a sampled row does not depend on the batch it is in.

use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

mod dense;

use dense::Dense;

use super::kinematics::{Kinematics, Track};
use super::networks::{self, AccurateNetworks, LOGVAR_RANGE};

/// A fully connected network as [`networks::Mlp`]: ELU between layers, linear output.
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    layers: Vec<Dense>,
}

/// Three buffers for a block's activations, reused from layer to layer and block to block:
/// two for the hidden layers in turn, one for an output row wider than the caller's.
#[derive(Debug, Default)]
struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
    out: Vec<f32>,
}

impl Mlp {
    fn from_tch(m: &networks::Mlp) -> Mlp {
        Mlp { layers: m.weights().into_iter().map(|(w, b)| Dense::new(&w, &b)).collect() }
    }

    /// The same network computing only the outputs `range`.
    fn outputs_of(&self, range: std::ops::Range<usize>) -> Mlp {
        let mut m = self.clone();
        let last = m.layers.last_mut().expect("at least one layer");
        *last = last.keep(range);
        m
    }

    pub(crate) fn inputs(&self) -> usize {
        self.layers[0].inputs()
    }

    pub(crate) fn outputs(&self) -> usize {
        self.layers.last().expect("at least one layer").outputs()
    }

    fn widest(&self) -> usize {
        self.layers.iter().map(|l| l.stride()).max().unwrap_or(0)
    }

    /// Rows per block: 512 up to width 512, fewer for wider layers so that a block's
    /// activation stays about 1 MiB: at width 64, 256 to 2048 rows ran alike (one thread on
    /// the 2-core Zen 3 measured).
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
        let mut stride = self.inputs();
        for (i, l) in hidden.iter().enumerate() {
            l.apply(if i == 0 { x } else { &src[..] }, stride, rows, &mut dst[..], true);
            stride = l.stride();
            std::mem::swap(&mut src, &mut dst);
        }
        let input = if hidden.is_empty() { x } else { &src[..] };
        let n = last.outputs();
        if last.stride() == n {
            last.apply(input, stride, rows, out, false);
        } else {
            // rows padded to the layer's stride, then copied out at the caller's width
            s.out.resize(rows * last.stride(), 0.0);
            last.apply(input, stride, rows, &mut s.out, false);
            for (o, y) in out[..rows * n].chunks_exact_mut(n).zip(s.out.chunks_exact(last.stride())) {
                o.copy_from_slice(&y[..n]);
            }
        }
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

/// What a sampled rollout of [`Accurate::sample_tracking`] needs besides the networks: a
/// sample whose controls follow from where it is (see
/// [`LearnedModel::sample_targets_from`](super::model::LearnedModel::sample_targets_from)).
pub(crate) struct TrackingSpec<'a, F, W, C> {
    /// Normalised start states, `[rows][state_dim]`.
    pub x0: &'a [f32],
    /// The same starts in physical units: where each row's positions are integrated from.
    pub x0_physical: &'a [&'a [f64]],
    pub steps: usize,
    /// As [`SampleSpec::draws`].
    pub draws: F,
    pub noise_scale: f32,
    pub channel_mean: [f32; 3],
    pub channel_std: [f32; 3],
    pub kinematics: Kinematics,
    /// The process noise walk's step and decay (see [`Kinematics::add_walk`]).
    pub walk_sigma: f64,
    pub walk_decay: f64,
    /// Row `r`'s generator of the walk's draws.
    pub walk_rng: W,
    /// Writes the normalised control of step `k` for a row at `track` into `out`.
    pub control: C,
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
        let mut input = Vec::with_capacity(z.len() + zu.len());
        for (a, b) in z.chunks_exact(nz).zip(zu.chunks_exact(nu)) {
            input.extend_from_slice(a);
            input.extend_from_slice(b);
        }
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

    /// Sampled rollouts' decoded channels (physical units), `[rows][1 + steps + 1][3]`: first
    /// those of the row's start latent mean, then of each sampled step from the start (see
    /// [`SampleSpec`]).
    pub(crate) fn sample_channels<F: Fn(usize, &mut [f32]) + Sync>(&self, spec: &SampleSpec<'_, F>) -> Vec<f64> {
        let (nz, nu, steps) = (self.nz, self.nu, spec.steps);
        let dx = self.state_encoder.inputs();
        let rows = spec.x0.len() / dx;
        // control latents' [mu, logvar], encoded once for all rows (whole batch, all cores)
        let mut encoded_u = self.control_encoder.forward(spec.controls);
        to_sigma(&mut encoded_u, nu);
        let per_row = nz + steps * nu;
        let out_row = (steps + 2) * 3;
        let block = self.dynamics.block_rows().min(self.channel_decoder.block_rows());
        let mut out = vec![0f64; rows * out_row];
        for_each_block(&mut out, block * out_row, steps.max(1), BlockBuffers::default, |b, i, out| {
            let r0 = i * block;
            let n = out.len() / out_row;
            self.begin_block(b, spec.x0, r0, n, per_row, &spec.draws);
            // the start means' channels first, which each row's reconstruction gap is taken from
            self.channels(b, out, 0, spec);
            self.draw_starts(b, per_row, spec.noise_scale);
            self.channels(b, out, 1, spec);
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
                self.channels(b, out, k + 2, spec);
            }
        });
        out
    }

    /// Sampled rollouts whose controls follow from each row's own state (see
    /// [`TrackingSpec`]): the positions `[rows][steps + 1][3]`, the start first. The draws
    /// are those of [`Self::sample_channels`] and the walk's, so a row does not depend on the
    /// batch it is in.
    pub(crate) fn sample_tracking<F, W, C>(&self, spec: &TrackingSpec<'_, F, W, C>) -> Vec<f64>
    where
        F: Fn(usize, &mut [f32]) + Sync,
        W: Fn(usize) -> Pcg64Mcg + Sync,
        C: Fn(usize, &Track, &mut [f32]) + Sync,
    {
        let (nz, nu, steps) = (self.nz, self.nu, spec.steps);
        let (dx, du) = (self.state_encoder.inputs(), self.control_encoder.inputs());
        let rows = spec.x0.len() / dx;
        let per_row = nz + steps * nu;
        let out_row = (steps + 1) * 3;
        let block =
            self.dynamics.block_rows().min(self.channel_decoder.block_rows()).min(self.control_encoder.block_rows());
        let mut out = vec![0f64; rows * out_row];
        let physical = |b: &BlockBuffers, r: usize| -> [f64; 3] {
            let p = &b.channels[r * 3..][..3];
            [0, 1, 2].map(|c| f64::from(p[c] * spec.channel_std[c] + spec.channel_mean[c]))
        };
        for_each_block(&mut out, block * out_row, steps.max(1), BlockBuffers::default, |b, i, out| {
            let r0 = i * block;
            let n = out.len() / out_row;
            self.begin_block(b, spec.x0, r0, n, per_row, &spec.draws);
            let mut walks: Vec<Pcg64Mcg> = (0..n).map(|r| (spec.walk_rng)(r0 + r)).collect();
            // each row's reconstruction gap, from its start mean's channels
            self.channel_decoder.forward_block(&b.z, n, &mut b.channels, &mut b.scratch);
            let gaps: Vec<[f64; 3]> =
                (0..n).map(|r| spec.kinematics.gap(spec.x0_physical[r0 + r], physical(b, r))).collect();
            self.draw_starts(b, per_row, spec.noise_scale);
            self.channel_decoder.forward_block(&b.z, n, &mut b.channels, &mut b.scratch);
            let mut tracks: Vec<Track> =
                (0..n).map(|r| spec.kinematics.track(spec.x0_physical[r0 + r], gaps[r], physical(b, r))).collect();
            let mut controls = vec![0f32; n * du];
            let mut encoded_u = vec![0f32; n * 2 * nu];
            b.input.resize(n * (nz + nu), 0.0);
            b.g.resize(n * nz, 0.0);
            for k in 0..=steps {
                for (o, t) in out.chunks_exact_mut(out_row).zip(&tracks) {
                    o[k * 3..][..3].copy_from_slice(&t.position);
                }
                if k == steps {
                    break;
                }
                for (t, u) in tracks.iter().zip(controls.chunks_exact_mut(du)) {
                    (spec.control)(k, t, u);
                }
                self.control_encoder.forward_block(&controls, n, &mut encoded_u, &mut b.scratch);
                to_sigma(&mut encoded_u, nu);
                for r in 0..n {
                    let eps = &b.eps[r * per_row + nz + k * nu..][..nu];
                    let input = &mut b.input[r * (nz + nu)..][..nz + nu];
                    input[..nz].copy_from_slice(&b.z[r * nz..][..nz]);
                    reparameterise(&encoded_u[r * 2 * nu..][..2 * nu], eps, spec.noise_scale, &mut input[nz..]);
                }
                self.dynamics.forward_block(&b.input, n, &mut b.g, &mut b.scratch);
                b.z.iter_mut().zip(&b.g).for_each(|(z, &g)| *z += g);
                self.channel_decoder.forward_block(&b.z, n, &mut b.channels, &mut b.scratch);
                for (r, t) in tracks.iter_mut().enumerate() {
                    let rng = &mut walks[r];
                    t.advance(physical(b, r), spec.walk_sigma, spec.walk_decay, || {
                        [0, 1, 2].map(|_| StandardNormal.sample(&mut *rng))
                    });
                }
            }
        });
        out
    }

    /// Begins the block of rows `r0 .. r0 + n` of a sampled rollout in `b`: their draws
    /// (`per_row` each), their starts `x0` encoded into `b.encoded` (`[mu, sigma]`) and `b.z`
    /// at the latent means.
    fn begin_block<F: Fn(usize, &mut [f32])>(
        &self,
        b: &mut BlockBuffers,
        x0: &[f32],
        r0: usize,
        n: usize,
        per_row: usize,
        draws: &F,
    ) {
        let (nz, dx) = (self.nz, self.state_encoder.inputs());
        b.eps.resize(n * per_row, 0.0);
        for (r, eps) in b.eps.chunks_exact_mut(per_row).enumerate() {
            draws(r0 + r, eps);
        }
        b.encoded.resize(n * 2 * nz, 0.0);
        self.state_encoder.forward_block(&x0[r0 * dx..(r0 + n) * dx], n, &mut b.encoded, &mut b.scratch);
        to_sigma(&mut b.encoded, nz);
        b.z.resize(n * nz, 0.0);
        b.channels.resize(n * 3, 0.0);
        for (z, e) in b.z.chunks_exact_mut(nz).zip(b.encoded.chunks_exact(2 * nz)) {
            z.copy_from_slice(&e[..nz]);
        }
    }

    /// Draws each row's start latent `b.z` about its mean in `b.encoded`, from the first
    /// draws of its row of `b.eps` (`per_row` wide).
    fn draw_starts(&self, b: &mut BlockBuffers, per_row: usize, scale: f32) {
        let nz = self.nz;
        for (r, z) in b.z.chunks_exact_mut(nz).enumerate() {
            reparameterise(&b.encoded[r * 2 * nz..][..2 * nz], &b.eps[r * per_row..][..nz], scale, z);
        }
    }

    /// Decodes the block's latents `b.z` into the channels at place `k` of each row of `out`.
    fn channels<F>(&self, b: &mut BlockBuffers, out: &mut [f64], k: usize, spec: &SampleSpec<'_, F>) {
        let n = b.z.len() / self.nz;
        self.channel_decoder.forward_block(&b.z, n, &mut b.channels, &mut b.scratch);
        let out_row = (spec.steps + 2) * 3;
        for (p, o) in b.channels.chunks_exact(3).zip(out.chunks_exact_mut(out_row)) {
            for c in 0..3 {
                o[k * 3 + c] = f64::from(p[c] * spec.channel_std[c] + spec.channel_mean[c]);
            }
        }
    }
}

/// One block's working arrays in [`Accurate::sample_channels`].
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
