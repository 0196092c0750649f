//! One dense layer on a block of rows, `y = x W^T + b` with the ELU fused: the CPU path's
//! only arithmetic of any weight.
//!
//! Why not a general sgemm: at the committed models' width (64 units, and 16, 23 or 3 at the
//! ends) an sgemm spends a fifth of its time packing each call's operands, and the bias and
//! ELU are a second pass over the product (`laplass bench sampler` profiled 33 % in the
//! kernel, 15 % in that pass and 9 % packing). Here the weights are packed once, at load, into
//! panels of 16 (or a last one of 8) output columns; a tile of [`TILE_ROWS`] input rows runs
//! through a panel with the accumulators in registers, starting from the bias; the ELU then
//! runs over the stored tile while it is in L1, its constants in the registers the
//! accumulators have freed. The input rows are read in place, so nothing is packed per call.
//!
//! AVX2 with FMA where the CPU has them (the build targets baseline x86-64); elsewhere the same
//! packing through plain loops, which the compiler vectorises for SSE2. Both sum each output
//! over the inputs in the same order, bias first, so a row's result does not depend on the
//! block it is in.

/// Input rows per register tile: 6 rows x 2 vectors = 12 of the 16 AVX registers as
/// accumulators, 2 for the panel's weights, 1 for the broadcast input.
const TILE_ROWS: usize = 6;

/// Output columns per full panel: two AVX vectors of 8 lanes.
const PANEL: usize = 16;

/// A panel's weights are grouped so that a group stays in the 32 KiB L1 data cache with the
/// tile's input rows: each tile of rows then runs through every panel of the group.
const GROUP_BYTES: usize = 16 * 1024;

/// A dense layer with its weights packed for [`Dense::apply`].
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    /// `W^T` panel after panel: panel `p` (width 16, the last possibly 8) holds for each input
    /// `k` its columns, zero past `outputs`.
    panels: Vec<f32>,
    /// `b`, zero past `outputs`, [`Self::stride`] long.
    bias: Vec<f32>,
    inputs: usize,
    outputs: usize,
}

impl Dense {
    /// The layer of weights `w` (`[outputs][inputs]`, row-major, as torch stores them) and
    /// bias `b`.
    pub(crate) fn new(w: &[f32], b: &[f32]) -> Dense {
        let outputs = b.len();
        let inputs = w.len().checked_div(outputs).unwrap_or(0);
        assert_eq!(w.len(), inputs * outputs, "weights of a {outputs}-output layer");
        let stride = outputs.next_multiple_of(8);
        let mut panels = Vec::with_capacity(inputs * stride);
        for (start, width) in panel_columns(stride) {
            for k in 0..inputs {
                panels.extend((start..start + width).map(|j| if j < outputs { w[j * inputs + k] } else { 0.0 }));
            }
        }
        let mut bias = b.to_vec();
        bias.resize(stride, 0.0);
        Dense { panels, bias, inputs, outputs }
    }

    pub(crate) fn inputs(&self) -> usize {
        self.inputs
    }

    pub(crate) fn outputs(&self) -> usize {
        self.outputs
    }

    /// Floats per output row as [`Self::apply`] writes it: the outputs rounded up to 8.
    pub(crate) fn stride(&self) -> usize {
        self.bias.len()
    }

    /// The same layer computing only the outputs `range`.
    pub(crate) fn keep(&self, range: std::ops::Range<usize>) -> Dense {
        let w: Vec<f32> =
            range.clone().flat_map(|j| (0..self.inputs).map(move |k| (j, k))).map(|(j, k)| self.weight(j, k)).collect();
        Dense::new(&w, &self.bias[range])
    }

    /// `W[j][k]`, read back from the panels.
    fn weight(&self, j: usize, k: usize) -> f32 {
        let p = j / PANEL;
        let width = panel_columns(self.stride()).nth(p).map_or(0, |(_, w)| w);
        self.panels[p * PANEL * self.inputs + k * width + j % PANEL]
    }

    /// `y = x W^T + b` for `rows` rows of `x`, rows `x_stride` floats apart (at least
    /// [`Self::inputs`]), into rows of `y` [`Self::stride`] apart; then ELU when `elu`. The
    /// padding columns of `y` come out as the padding of `b` makes them (zero, or ELU of zero).
    pub(crate) fn apply(&self, x: &[f32], x_stride: usize, rows: usize, y: &mut [f32], elu: bool) {
        if rows == 0 {
            return;
        }
        let (k, s) = (self.inputs, self.stride());
        assert!(x_stride >= k && x.len() >= (rows - 1) * x_stride + k, "{rows} input rows of {k} floats");
        assert!(y.len() >= rows * s, "{rows} output rows of {s} floats");
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has the features (checked just above); the slices hold the rows
            // the tiles read and write (asserted above).
            unsafe { avx2::apply(self, x, x_stride, rows, y, elu) };
            return;
        }
        self.apply_portable(x, x_stride, rows, y, elu);
    }

    fn apply_portable(&self, x: &[f32], x_stride: usize, rows: usize, y: &mut [f32], elu: bool) {
        let (k, s) = (self.inputs, self.stride());
        for r in 0..rows {
            let (x, y) = (&x[r * x_stride..][..k], &mut y[r * s..][..s]);
            y.copy_from_slice(&self.bias);
            for (p, (start, width)) in panel_columns(s).enumerate() {
                let w = &self.panels[p * PANEL * k..][..k * width];
                let y = &mut y[start..start + width];
                for (&a, w) in x.iter().zip(w.chunks_exact(width)) {
                    y.iter_mut().zip(w).for_each(|(y, &w)| *y += a * w);
                }
            }
            if elu {
                y.iter_mut().for_each(|v| *v = elu_f32::<false>(*v));
            }
        }
    }
}

/// `(first column, width)` of each panel of a layer whose rows are `stride` floats.
fn panel_columns(stride: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..stride.div_ceil(PANEL)).map(move |p| (p * PANEL, (stride - p * PANEL).min(PANEL)))
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{panel_columns, Dense, GROUP_BYTES, PANEL, TILE_ROWS};

    /// [`Dense::apply`] on AVX2 with FMA, its checks done.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn apply(d: &Dense, x: &[f32], xs: usize, rows: usize, y: &mut [f32], elu: bool) {
        // SAFETY: the caller checked that the rows of `x` and `y` hold every tile; the
        // panels hold `inputs` rows of each panel's width.
        unsafe {
            let (k, ys) = (d.inputs, d.stride());
            let panels: Vec<(usize, usize)> = panel_columns(ys).collect();
            let group = (GROUP_BYTES / (k.max(1) * PANEL * 4)).max(1);
            let (x, y) = (x.as_ptr(), y.as_mut_ptr());
            for panels in panels.chunks(group) {
                let mut r = 0;
                while r < rows {
                    let m = (rows - r).min(TILE_ROWS);
                    for &(start, width) in panels {
                        let w = d.panels.as_ptr().add(start * k);
                        let (b, x, y) = (d.bias.as_ptr().add(start), x.add(r * xs), y.add(r * ys + start));
                        // one instance per tile shape, so that the accumulators are registers
                        match (m, width == PANEL) {
                            (6, true) => tile::<6, 2>(x, xs, k, w, b, y, ys, elu),
                            (5, true) => tile::<5, 2>(x, xs, k, w, b, y, ys, elu),
                            (4, true) => tile::<4, 2>(x, xs, k, w, b, y, ys, elu),
                            (3, true) => tile::<3, 2>(x, xs, k, w, b, y, ys, elu),
                            (2, true) => tile::<2, 2>(x, xs, k, w, b, y, ys, elu),
                            (1, true) => tile::<1, 2>(x, xs, k, w, b, y, ys, elu),
                            (6, false) => tile::<6, 1>(x, xs, k, w, b, y, ys, elu),
                            (5, false) => tile::<5, 1>(x, xs, k, w, b, y, ys, elu),
                            (4, false) => tile::<4, 1>(x, xs, k, w, b, y, ys, elu),
                            (3, false) => tile::<3, 1>(x, xs, k, w, b, y, ys, elu),
                            (2, false) => tile::<2, 1>(x, xs, k, w, b, y, ys, elu),
                            _ => tile::<1, 1>(x, xs, k, w, b, y, ys, elu),
                        }
                    }
                    r += m;
                }
            }
        }
    }

    /// `M` rows through one panel of `V` vectors (8 columns each): the accumulators start at
    /// the bias, take one broadcast input times the panel's row of weights per input, and
    /// get the ELU before the store.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const M: usize, const V: usize>(
        x: *const f32,
        xs: usize,
        k: usize,
        w: *const f32,
        b: *const f32,
        y: *mut f32,
        ys: usize,
        elu: bool,
    ) {
        // SAFETY: the caller passes `M` rows of `k` inputs at `x`, `M` output rows of `8 V`
        // floats at `y`, `k` rows of `8 V` weights at `w` and `8 V` biases at `b`.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); V]; M];
            for row in acc.iter_mut() {
                for (v, a) in row.iter_mut().enumerate() {
                    *a = _mm256_loadu_ps(b.add(8 * v));
                }
            }
            for i in 0..k {
                let mut wv = [_mm256_setzero_ps(); V];
                for (v, wv) in wv.iter_mut().enumerate() {
                    *wv = _mm256_loadu_ps(w.add(i * 8 * V + 8 * v));
                }
                for (r, row) in acc.iter_mut().enumerate() {
                    let a = _mm256_broadcast_ss(&*x.add(r * xs + i));
                    for (acc, &wv) in row.iter_mut().zip(&wv) {
                        *acc = _mm256_fmadd_ps(a, wv, *acc);
                    }
                }
            }
            for (r, row) in acc.iter().enumerate() {
                for (v, &a) in row.iter().enumerate() {
                    _mm256_storeu_ps(y.add(r * ys + 8 * v), a);
                }
            }
            // the ELU as a loop of its own over the stored tile (in L1): there its dozen
            // constants stay in registers, which beside 12 live accumulators they cannot
            if elu {
                for r in 0..M {
                    for v in 0..V {
                        let p = y.add(r * ys + 8 * v);
                        _mm256_storeu_ps(p, elu8(_mm256_loadu_ps(p)));
                    }
                }
            }
        }
    }

    /// [`super::elu_f32`] on 8 lanes: the same exponential, the polynomial in another order.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn elu8(x: __m256) -> __m256 {
        let c = _mm256_set1_ps;
        let zero = _mm256_setzero_ps();
        // min first: with a NaN input it gives 0, as f32::min does
        let xn = _mm256_max_ps(_mm256_min_ps(x, zero), c(super::EXP_FLOOR));
        // the exponent bias rides in the rounding constant: `shifted`'s low mantissa bits
        // are then `n + 127` (one constant and one integer add fewer than the scalar form)
        let round = c(super::ROUND + 127.0);
        let shifted = _mm256_fmadd_ps(xn, c(std::f32::consts::LOG2_E), round);
        let n = _mm256_sub_ps(shifted, round);
        let r = _mm256_fmadd_ps(n, c(super::LN2_LO), _mm256_fmadd_ps(n, c(super::LN2_HI), xn));
        // the polynomial by Estrin's scheme, not Horner's: three dependent steps instead of
        // five, which is what bounds this function's rate (its chain of dependent operations
        // fills the scheduler long before the arithmetic units)
        let a = super::EXP_POLY.map(|k| c(k));
        let r2 = _mm256_mul_ps(r, r);
        let (q0, q1, q2) =
            (_mm256_fmadd_ps(a[4], r, a[5]), _mm256_fmadd_ps(a[2], r, a[3]), _mm256_fmadd_ps(a[0], r, a[1]));
        let p = _mm256_fmadd_ps(_mm256_fmadd_ps(q2, r2, q1), r2, q0);
        let one = c(1.0);
        let p = _mm256_add_ps(_mm256_fmadd_ps(p, r2, r), one);
        let biased = _mm256_sub_epi32(_mm256_castps_si256(shifted), _mm256_set1_epi32(super::ROUND.to_bits() as i32));
        let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(biased));
        // e^min(x, 0) - 1 is exactly 0 for x > 0, so ELU is max(0, x) plus it (and NaN stays
        // NaN: max gives its second operand for NaN). Not a blend: LLVM turns a blend whose
        // other side is the value loaded from the store's address into a masked store,
        // microcoded on Zen and three times slower than all of this.
        _mm256_add_ps(_mm256_max_ps(zero, x), _mm256_fmsub_ps(p, scale, one))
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

/// Adding 1.5 * 2^23 rounds an f32 to an integer, which then sits in the low mantissa bits.
const ROUND: f32 = 12_582_912.0;
/// `ln 2` split so that `n * LN2_HI` is exact (with the sign of the reduction).
const LN2_HI: f32 = -0.693_359_4;
const LN2_LO: f32 = 2.121_944_4e-4;
/// Cephes' single-precision polynomial of `e^r` about 0, highest power first.
const EXP_POLY: [f32; 6] = [1.987_569_1e-4, 1.398_199_9e-3, 8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 0.5];
/// Where [`exp_nonpositive`] stops following its input (see there).
const EXP_FLOOR: f32 = -80.0;

/// ELU, `x` for `x > 0` and `e^x - 1` otherwise (NaN stays NaN), branch-free so that a loop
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
    let x = x.max(EXP_FLOOR);
    let shifted = mul_add::<FMA>(x, std::f32::consts::LOG2_E, ROUND);
    let n = shifted - ROUND;
    let r = mul_add::<FMA>(n, LN2_LO, mul_add::<FMA>(n, LN2_HI, x));
    let mut p = EXP_POLY[0];
    for c in &EXP_POLY[1..] {
        p = mul_add::<FMA>(p, r, *c);
    }
    let p = mul_add::<FMA>(p, r * r, r) + 1.0;
    let k = shifted.to_bits() as i32 - ROUND.to_bits() as i32;
    p * f32::from_bits(((k + 127) << 23) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn random(n: usize, rng: &mut Pcg64Mcg) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// The layer in f64, the straightforward way.
    fn reference(w: &[f32], b: &[f32], x: &[f32], rows: usize, elu: bool) -> Vec<f64> {
        let (n, k) = (b.len(), w.len() / b.len());
        let mut y = Vec::with_capacity(rows * n);
        for r in 0..rows {
            for j in 0..n {
                let v =
                    f64::from(b[j]) + (0..k).map(|i| f64::from(x[r * k + i]) * f64::from(w[j * k + i])).sum::<f64>();
                y.push(if elu && v <= 0.0 { v.exp_m1() } else { v });
            }
        }
        y
    }

    #[test]
    fn every_shape_matches_the_reference_on_both_paths() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        // widths on both sides of a panel and of 8, row counts on both sides of a tile, and a
        // wide layer that splits into panel groups
        for (k, n) in [(23, 64), (64, 64), (64, 3), (16, 13), (13, 32), (7, 24), (1, 1), (500, 40)] {
            for rows in [1, 5, 6, 7, 13] {
                let (w, b, x) = (random(n * k, &mut rng), random(n, &mut rng), random(rows * k, &mut rng));
                let d = Dense::new(&w, &b);
                for elu in [false, true] {
                    let want = reference(&w, &b, &x, rows, elu);
                    let s = d.stride();
                    let mut fast = vec![f32::NAN; rows * s];
                    d.apply(&x, k, rows, &mut fast, elu);
                    let mut portable = vec![f32::NAN; rows * s];
                    d.apply_portable(&x, k, rows, &mut portable, elu);
                    for (name, got) in [("dispatched", &fast), ("portable", &portable)] {
                        for r in 0..rows {
                            for j in 0..n {
                                let (g, e) = (f64::from(got[r * s + j]), want[r * n + j]);
                                assert!(
                                    (g - e).abs() < 1e-5 * (k as f64).sqrt(),
                                    "{name} {k}x{n}, {rows} rows: {g} against {e}"
                                );
                            }
                            assert!(got[r * s + n..(r + 1) * s].iter().all(|&v| v == 0.0), "padding of {k}x{n}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn rows_are_read_in_place_at_their_stride() {
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        let (k, n, rows) = (10, 20, 8);
        let (w, b) = (random(n * k, &mut rng), random(n, &mut rng));
        let d = Dense::new(&w, &b);
        // the inputs are the first k of every 16 floats; the rest must not be read as input
        let wide: Vec<f32> = (0..rows * 16).map(|i| if i % 16 < k { i as f32 * 0.01 } else { f32::NAN }).collect();
        let compact: Vec<f32> = wide.chunks(16).flat_map(|r| r[..k].to_vec()).collect();
        let (mut a, mut c) = (vec![0.0; rows * d.stride()], vec![0.0; rows * d.stride()]);
        d.apply(&wide, 16, rows, &mut a, true);
        d.apply(&compact, k, rows, &mut c, true);
        assert_eq!(a, c);
    }

    #[test]
    fn kept_outputs_are_the_same_outputs() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let (k, n, rows) = (64, 13, 9);
        let (w, b, x) = (random(n * k, &mut rng), random(n, &mut rng), random(rows * k, &mut rng));
        let (d, kept) = (Dense::new(&w, &b), Dense::new(&w, &b).keep(3..6));
        assert_eq!((kept.inputs(), kept.outputs()), (k, 3));
        let (mut all, mut some) = (vec![0.0; rows * d.stride()], vec![0.0; rows * kept.stride()]);
        d.apply(&x, k, rows, &mut all, false);
        kept.apply(&x, k, rows, &mut some, false);
        for r in 0..rows {
            assert_eq!(&some[r * kept.stride()..][..3], &all[r * d.stride() + 3..][..3]);
        }
    }

    #[test]
    fn elu_matches_the_library_to_float_rounding() {
        let xs: Vec<f32> = (-200_000..=20_000).map(|i| i as f32 * 5e-4).chain([-1e4, f32::NEG_INFINITY]).collect();
        let want: Vec<f32> = xs.iter().map(|&x| if x > 0.0 { x } else { x.exp_m1() }).collect();
        let unfused: Vec<f32> = xs.iter().map(|&x| elu_f32::<false>(x)).collect();
        // through a one-input layer of weight 1: the dispatched path's own ELU
        let identity = Dense::new(&[1.0], &[0.0]);
        let mut dispatched = vec![0.0; xs.len() * identity.stride()];
        identity.apply(&xs, 1, xs.len(), &mut dispatched, true);
        let dispatched: Vec<f32> = dispatched.chunks(identity.stride()).map(|r| r[0]).collect();
        for got in [unfused, dispatched] {
            let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(worst < 2e-7, "largest difference {worst}");
        }
        let mut nan = vec![0.0; identity.stride()];
        identity.apply(&[f32::NAN], 1, 1, &mut nan, true);
        assert!(elu_f32::<false>(f32::NAN).is_nan() && nan[0].is_nan());
        // never a subnormal on the way, however negative the input
        assert!((0..2000).map(|i| -0.1 * i as f32).chain([-1e30]).all(|x| exp_nonpositive::<false>(x).is_normal()));
    }
}
