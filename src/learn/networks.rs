//! The networks of the learned dynamics (the paper's Fig. "Architecture for accurate learned
//! dynamics" and "approximate linear latent dynamics"), on tch.
//!
//! - [`Vae`]: an encoder to a diagonal Gaussian `N(mu, sigma^2)` and a decoder back; one for the
//!   state (`z_x`), one for the control (`z_u`).
//! - [`LatentDynamics`]: how the accurate model steps. The paper does not say. Here it is a
//!   residual network in the latent space, `z_{x,t+1} = z_{x,t} + g(z_{x,t}, z_{u,t})`, and an
//!   m-step prediction is a latent rollout decoded at each step (the state is encoded once, at
//!   the start). Why latent rather than decode-re-encode at each step: the validator runs this
//!   10^4 times per step, and a latent step costs one small network where a real-space step
//!   costs three (decoder, state encoder, control encoder); the m-step prediction loss trains
//!   exactly the rollout that is sampled. Why residual: at a 100 ms step the state changes by a
//!   small fraction of its range, and `g` then starts near the identity map.
//! - [`LatentLinear`]: the paper's single-layer perceptron `K`, `z_{x,t+1} = A z_x + B z_u + c`
//!   (the bias `c` keeps the map affine, which a QP takes as well as a linear one).
//!
//! All inputs and outputs are in the normalised coordinates of
//! [`Normalization`](super::dataset::Normalization); batches are `[..., dim]` f32 tensors.

use laplass_problem::layout::ControlLayout;
use serde::{Deserialize, Serialize};
use tch::{nn, nn::Module, Tensor};

/// Sizes of the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Architecture {
    pub state_dim: usize,
    pub control_dim: usize,
    /// Latent state size (the paper: 9).
    pub latent_state: usize,
    /// Latent control size (the paper: 7).
    pub latent_control: usize,
    /// Hidden layers of each encoder, decoder and of the latent dynamics (the paper: 4).
    pub layers: usize,
    /// Units per hidden layer (the paper: 500).
    pub width: usize,
}

impl Architecture {
    /// Multiply-adds of one accurate-model step for one trajectory as the validator samples
    /// it: the latent dynamics plus the state decoder, and for a model of position targets
    /// the control encoder (each trajectory's control follows from its own state, see
    /// `LearnedModel::sample_targets_from`); rotor speeds are encoded once per step for all
    /// samples, so they do not count per trajectory.
    pub fn sampling_macs_per_step(&self, control: ControlLayout) -> usize {
        let mlp = |i: usize, o: usize| {
            let h = self.width;
            i * h + (self.layers.saturating_sub(1)) * h * h + h * o
        };
        let encoder = match control {
            ControlLayout::PositionTarget => mlp(self.control_dim, 2 * self.latent_control),
            ControlLayout::RotorSpeeds => 0,
        };
        mlp(self.latent_state + self.latent_control, self.latent_state)
            + mlp(self.latent_state, self.state_dim)
            + encoder
    }
}

/// Fully connected network with ELU between layers (smooth, so rollouts through it have
/// smooth sensitivities) and a linear output.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    pub fn new(p: nn::Path, input: usize, hidden: usize, width: usize, output: usize) -> Mlp {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(width, hidden));
        dims.push(output);
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, d)| nn::linear(&p / i, d[0] as i64, d[1] as i64, Default::default()))
            .collect();
        Mlp { layers }
    }

    /// Each layer's weight (`[outputs][inputs]` row-major) and bias, copied to the CPU.
    pub(crate) fn weights(&self) -> Vec<(Vec<f32>, Vec<f32>)> {
        let flat = |t: &Tensor| -> Vec<f32> {
            Vec::try_from(t.to_device(tch::Device::Cpu).to_kind(tch::Kind::Float).flatten(0, -1))
                .expect("a float tensor")
        };
        self.layers
            .iter()
            .map(|l| {
                let b = l.bs.as_ref().map_or_else(|| vec![0.0; l.ws.size()[0] as usize], flat);
                (flat(&l.ws), b)
            })
            .collect()
    }

    /// Zeroes the output layer, so the network starts as the constant 0.
    fn zero_output(mut self) -> Mlp {
        let last = self.layers.last_mut().expect("at least one layer");
        tch::no_grad(|| {
            let _ = last.ws.zero_();
            if let Some(b) = &mut last.bs {
                let _ = b.zero_();
            }
        });
        self
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = self.layers[0].forward(x);
        for l in &self.layers[1..] {
            h = l.forward(&h.elu());
        }
        h
    }
}

/// Log-variances are clamped to this range: `exp(-12)` is far below any noise the data
/// resolve, `exp(4)` far above, and unbounded values overflow `exp` early in training.
pub(crate) const LOGVAR_RANGE: (f64, f64) = (-12.0, 4.0);

/// A variational autoencoder with a diagonal Gaussian latent.
#[derive(Debug)]
pub struct Vae {
    encoder: Mlp,
    decoder: Mlp,
    latent: i64,
}

impl Vae {
    pub fn new(p: nn::Path, dim: usize, latent: usize, hidden: usize, width: usize) -> Vae {
        Vae {
            encoder: Mlp::new(&p / "encoder", dim, hidden, width, 2 * latent),
            decoder: Mlp::new(&p / "decoder", latent, hidden, width, dim),
            latent: latent as i64,
        }
    }

    /// `(mu, logvar)` of the latent distribution of each row of `x`.
    pub fn encode(&self, x: &Tensor) -> (Tensor, Tensor) {
        let h = self.encoder.forward(x);
        let mu = h.narrow(-1, 0, self.latent);
        let logvar = h.narrow(-1, self.latent, self.latent).clamp(LOGVAR_RANGE.0, LOGVAR_RANGE.1);
        (mu, logvar)
    }

    pub fn decode(&self, z: &Tensor) -> Tensor {
        self.decoder.forward(z)
    }

    pub(crate) fn encoder(&self) -> &Mlp {
        &self.encoder
    }

    pub(crate) fn decoder(&self) -> &Mlp {
        &self.decoder
    }
}

/// `z + sigma * eps`, the reparameterised sample (`scale` multiplies sigma).
pub fn reparameterise(mu: &Tensor, logvar: &Tensor, eps: &Tensor, scale: f64) -> Tensor {
    mu + (logvar * 0.5).exp() * eps * scale
}

/// KL divergence of `N(mu, exp(logvar))` from `N(0, I)`, summed over the latent, averaged over
/// all other dimensions.
pub fn kl_to_standard_normal(mu: &Tensor, logvar: &Tensor) -> Tensor {
    let per_dim = (logvar.exp() + mu.square() - 1.0 - logvar) * 0.5;
    per_dim.sum_dim_intlist(-1, false, tch::Kind::Float).mean(tch::Kind::Float)
}

/// The accurate model's latent step, `z' = z + g([z, z_u])`.
#[derive(Debug)]
pub struct LatentDynamics {
    g: Mlp,
}

impl LatentDynamics {
    /// Starts as the identity map (`g = 0`): a randomly initialised residual compounds over
    /// an m-step rollout and makes the first epochs' losses explode.
    pub fn new(p: nn::Path, a: &Architecture) -> LatentDynamics {
        LatentDynamics {
            g: Mlp::new(p, a.latent_state + a.latent_control, a.layers, a.width, a.latent_state).zero_output(),
        }
    }

    pub fn step(&self, z: &Tensor, zu: &Tensor) -> Tensor {
        z + self.g.forward(&Tensor::cat(&[z, zu], -1))
    }

    pub(crate) fn g(&self) -> &Mlp {
        &self.g
    }
}

/// The approximate linear latent model `z' = A z + B z_u + c` the planner uses.
#[derive(Debug)]
pub struct LatentLinear {
    pub a: Tensor,
    pub b: Tensor,
    pub c: Tensor,
}

impl LatentLinear {
    /// Starts at `A = I, B = 0, c = 0` ("the latent state stays"); training fits it.
    pub fn new(p: nn::Path, a: &Architecture) -> LatentLinear {
        let (nz, nu) = (a.latent_state as i64, a.latent_control as i64);
        let eye = Tensor::eye(nz, (tch::Kind::Float, p.device()));
        LatentLinear { a: p.var_copy("A", &eye), b: p.zeros("B", &[nz, nu]), c: p.zeros("c", &[nz]) }
    }

    pub fn step(&self, z: &Tensor, zu: &Tensor) -> Tensor {
        z.matmul(&self.a.tr()) + zu.matmul(&self.b.tr()) + &self.c
    }
}

/// Everything the accurate model consists of: the two VAEs and the latent dynamics, on one
/// variable store (trained together).
#[derive(Debug)]
pub struct AccurateNetworks {
    pub state: Vae,
    pub control: Vae,
    pub dynamics: LatentDynamics,
}

impl AccurateNetworks {
    pub fn new(p: nn::Path, a: &Architecture) -> AccurateNetworks {
        AccurateNetworks {
            state: Vae::new(&p / "state_vae", a.state_dim, a.latent_state, a.layers, a.width),
            control: Vae::new(&p / "control_vae", a.control_dim, a.latent_control, a.layers, a.width),
            dynamics: LatentDynamics::new(&p / "latent_dynamics", a),
        }
    }
}
