//! `laplass risk`: the collision probability of one Gaussian with one ellipsoid.
//!
//! Vectors and matrices are comma-separated numbers, matrices row-major; the dimension (2 or
//! 3) is taken from `--mean` and every other argument must match it. Plain output is the
//! probability alone on one line, in shortest round-trip exponent form; `--json` prints an
//! object with `probability`, `method` and `dim` (and `samples`, `seed`, `std_error` for
//! `mc`).

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use laplass::flow_tube::Gaussian;
use laplass::risk::{collision_probability, RiskError};
use laplass_problem::obstacle::Ellipsoid;
use laplass_problem::settings::RiskMethod;
use nalgebra::{DMatrix, DVector};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Exact (accurate far into the lower tail).
    Exact,
    /// Liu-Tang-Zhang approximation, as in the paper (under-reports in the lower tail).
    Ltz,
    /// Monte Carlo with --samples draws from --seed.
    Mc,
}

#[derive(Debug, Args)]
pub struct RiskArgs {
    /// Mean of the Gaussian, e.g. 0,0 (2-D) or 0,0,1 (3-D).
    #[arg(long, allow_hyphen_values = true)]
    pub mean: String,
    /// Covariance, row-major: 4 numbers in 2-D, 9 in 3-D; symmetric positive semidefinite.
    #[arg(long, allow_hyphen_values = true)]
    pub cov: String,
    /// Obstacle centre c.
    #[arg(long, allow_hyphen_values = true)]
    pub center: String,
    /// Obstacle shape matrix E of {x : (x-c)^T E (x-c) <= 1}, row-major, symmetric positive
    /// definite.
    #[arg(long, allow_hyphen_values = true)]
    pub matrix: String,
    /// How to compute the probability.
    #[arg(long, value_enum, default_value_t = MethodArg::Exact)]
    pub method: MethodArg,
    /// Monte Carlo samples (with --method mc).
    #[arg(long, default_value_t = 1_000_000)]
    pub samples: usize,
    /// Monte Carlo seed (with --method mc).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print a JSON object instead of the bare probability.
    #[arg(long)]
    pub json: bool,
}

/// Parses `text` as comma-separated finite numbers for `flag`.
fn numbers(flag: &str, text: &str) -> Result<Vec<f64>> {
    text.split(',')
        .map(|s| {
            let s = s.trim();
            let x: f64 = s
                .parse()
                .with_context(|| format!("{flag}: `{s}` is not a number (expected comma-separated numbers)"))?;
            if !x.is_finite() {
                bail!("{flag}: `{s}` is not a finite number");
            }
            Ok(x)
        })
        .collect()
}

fn vector(flag: &str, text: &str, n: usize) -> Result<DVector<f64>> {
    let v = numbers(flag, text)?;
    if v.len() != n {
        bail!("{flag}: expected {n} comma-separated numbers (a {n}-D vector, like --mean), got {}", v.len());
    }
    Ok(DVector::from_vec(v))
}

/// A symmetric `n x n` matrix from `n^2` row-major numbers.
fn matrix(flag: &str, text: &str, n: usize) -> Result<DMatrix<f64>> {
    let v = numbers(flag, text)?;
    if v.len() != n * n {
        bail!("{flag}: expected {} comma-separated numbers (a {n}x{n} matrix, row-major), got {}", n * n, v.len());
    }
    let m = DMatrix::from_row_slice(n, n, &v);
    let scale = m.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    for i in 0..n {
        for j in 0..i {
            if (m[(i, j)] - m[(j, i)]).abs() > 1e-9 * scale {
                bail!(
                    "{flag}: the matrix must be symmetric, but entry ({},{}) = {} differs from ({},{}) = {}",
                    i + 1,
                    j + 1,
                    m[(i, j)],
                    j + 1,
                    i + 1,
                    m[(j, i)]
                );
            }
        }
    }
    Ok(m)
}

pub fn run(args: RiskArgs) -> Result<()> {
    let mean = numbers("--mean", &args.mean)?;
    let n = mean.len();
    if n != 2 && n != 3 {
        bail!("--mean: expected 2 or 3 comma-separated numbers (the dimension), got {n}");
    }
    let g = Gaussian { mean: DVector::from_vec(mean), cov: matrix("--cov", &args.cov, n)? };
    let obstacle =
        Ellipsoid { center: vector("--center", &args.center, n)?, shape: matrix("--matrix", &args.matrix, n)? };
    let method = match args.method {
        MethodArg::Exact => RiskMethod::Exact,
        MethodArg::Ltz => RiskMethod::Ltz,
        MethodArg::Mc => {
            if args.samples == 0 {
                bail!("--samples: expected a positive number of Monte Carlo samples, got 0");
            }
            RiskMethod::MonteCarlo { samples: args.samples, seed: args.seed }
        }
    };
    let p = collision_probability(&g, &obstacle, &method).map_err(|e| match e {
        RiskError::CovarianceNotPositiveSemidefinite { min_eigenvalue } => anyhow::anyhow!(
            "--cov: the covariance must be positive semidefinite, but it has eigenvalue {min_eigenvalue:e}"
        ),
        RiskError::ShapeNotPositiveDefinite { min_eigenvalue } => anyhow::anyhow!(
            "--matrix: the shape matrix must be positive definite, but it has eigenvalue {min_eigenvalue:e}"
        ),
        other => anyhow::Error::new(other),
    })?;
    if args.json {
        let mut out = serde_json::json!({ "probability": p, "method": method.name(), "dim": n });
        if let RiskMethod::MonteCarlo { samples, seed } = method {
            out["samples"] = samples.into();
            out["seed"] = seed.into();
            out["std_error"] = (p * (1.0 - p) / samples as f64).sqrt().into();
        }
        println!("{out}");
    } else {
        println!("{p:e}");
    }
    Ok(())
}
