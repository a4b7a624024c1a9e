//! Levenberg–Marquardt for many small independent problems at once, written like Ceres'
//! `tiny_solver`: named options with documented defaults, a [`Summary`] per problem,
//! stop reasons named after their exact conditions, and a guard that rejects steps whose
//! parameters or cost are not finite.
//!
//! Each problem is one channel of one cluster (1 + 3K parameters). The caller evaluates
//! all problems' normal equations in one bulk call per iteration (a backend pass over
//! the samples); the step control here runs on the CPU.
//!
//! Conventions: `cost = sum_s w_s e_s²` (no ½), `g = Jᵀ W e`, `H = Jᵀ W J`; the damped
//! step solves `(H + D / radius) δ = -g` with `D` the diagonal of `H` clamped to
//! `[min_diagonal, max_diagonal]` (Ceres' trust-region form of LM). Parameters are kept
//! in their box (`LmParameters::bounds`) by projecting every step, as Gpufit does.

/// Most parameters of one problem: the normal equations are fixed-size arrays of this
/// side, so a step costs no allocation. A three-lobe Lafortune channel has 10; the three
/// channels of a three-lobe basis BRDF with its lobes' shapes shared across channels
/// (`model::shared`) have 18.
pub const MAX_PARAMS: usize = 18;

/// A parameter vector the solver can step: at most [`MAX_PARAMS`] values, each in a box.
/// Lafortune channels (`ChannelParams`, in the model) are one; camera poses (`register`) another.
pub trait LmParameters: Copy {
    fn count(&self) -> usize;
    /// The values, at least [`LmParameters::count`] of them (at most [`MAX_PARAMS`]).
    fn values(&self) -> &[f64];
    fn values_mut(&mut self) -> &mut [f64];
    /// Lower and upper bound of parameter `i`.
    fn bounds(&self, i: usize) -> (f64, f64);
    /// Project onto the box.
    fn clamp(&mut self) {
        for i in 0..self.count() {
            let (lo, hi) = self.bounds(i);
            let v = &mut self.values_mut()[i];
            *v = v.clamp(lo, hi);
        }
    }
    fn is_finite(&self) -> bool {
        self.values()[..self.count()].iter().all(|v| v.is_finite())
    }
    /// Constraints beyond the box. Starts are mapped into the set
    /// ([`LmParameters::make_admissible`]); a step out of it is rejected (the trust region
    /// shrinks). Default: all are admissible.
    fn is_admissible(&self) -> bool {
        true
    }
    /// Map parameters (already in their box) into the admissible set, like the box's
    /// projection. Default: nothing to do.
    fn make_admissible(&mut self) {}
    /// The constraints of the first phase (see [`solve`]); a step is rejected when it
    /// leaves them from a point inside. Default: [`LmParameters::is_admissible`].
    fn is_admissible_relaxed(&self) -> bool {
        self.is_admissible()
    }
}

#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct LmOptions {
    /// Most iterations (evaluations after the first). Default 100.
    pub max_iterations: usize,
    /// Stop when the largest component of the projected gradient `|2 g|` is at most this.
    /// Default 1e-14.
    pub gradient_tolerance: f64,
    /// Stop when the step is at most `parameter_tolerance * (|θ| + parameter_tolerance)`.
    /// Default 1e-9.
    pub parameter_tolerance: f64,
    /// Stop when an accepted step lowers the cost by less than `function_tolerance * cost`.
    /// Default 1e-10.
    pub function_tolerance: f64,
    /// Starting trust-region radius (inverse damping). Default 1e3.
    pub initial_trust_region_radius: f64,
    /// Stop when repeated rejections shrink the radius below this. Default 1e-20.
    pub min_trust_region_radius: f64,
    /// Upper limit of the radius. Default 1e16.
    pub max_trust_region_radius: f64,
    /// Clamp of diag(H) used for damping. Defaults 1e-12 and 1e32.
    pub min_diagonal: f64,
    pub max_diagonal: f64,
    /// Accept a step when actual / predicted decrease exceeds this. Default 1e-3.
    pub min_relative_decrease: f64,
    /// Relative precision of the evaluated cost: stop when a step's predicted decrease is
    /// at most `cost_precision * cost`, since evaluating it could not tell a gain from
    /// rounding. Default 0 (off: the CPU backend sums in f64); fits raise it to
    /// [`crate::backend::Backend::cost_precision`] (f32 GPU sums).
    pub cost_precision: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iterations: 100,
            gradient_tolerance: 1e-14,
            parameter_tolerance: 1e-9,
            function_tolerance: 1e-10,
            initial_trust_region_radius: 1e3,
            min_trust_region_radius: 1e-20,
            max_trust_region_radius: 1e16,
            min_diagonal: 1e-12,
            max_diagonal: 1e32,
            min_relative_decrease: 1e-3,
            cost_precision: 0.0,
        }
    }
}

/// Why a problem stopped, named after the exact condition that held.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum StopReason {
    /// `max |2 g_i| <= gradient_tolerance` (projected onto the box).
    GradientBelowTolerance,
    /// `|δ| <= parameter_tolerance * (|θ| + parameter_tolerance)`.
    StepBelowParameterTolerance,
    /// An accepted step lowered the cost by less than `function_tolerance * cost`.
    CostChangeBelowFunctionTolerance,
    /// The cost is exactly zero.
    CostZero,
    /// The step's predicted decrease is at most `cost_precision * cost`.
    PredictedDecreaseBelowCostPrecision,
    /// Rejected steps shrank the radius below `min_trust_region_radius`.
    TrustRegionBelowMinimum,
    /// `max_iterations` reached.
    MaxIterationsReached,
    /// The problem has no samples.
    NoData,
}

/// What happened to one problem.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Summary {
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
    pub accepted_steps: usize,
    pub rejected_steps: usize,
    /// Steps rejected because the parameters or the cost were not finite, or the damped
    /// system could not be factorised.
    pub non_finite_steps: usize,
    /// Steps rejected because they left the admissible set
    /// ([`LmParameters::is_admissible`], e.g. a lobe reflecting more than it receives).
    pub inadmissible_steps: usize,
    pub stop: StopReason,
}

pub(crate) struct State<P> {
    pub(crate) params: P,
    pub(crate) ne: NormalEquations,
    pub(crate) radius: f64,
    pub(crate) decrease_factor: f64,
    pub(crate) summary: Summary,
    pub(crate) done: bool,
    /// The candidate being evaluated this round and its predicted decrease.
    pub(crate) candidate: Option<(P, f64)>,
}

/// Gradient component i, zeroed where the parameter sits on a bound and descent would
/// leave the box.
pub(crate) fn projected_gradient<P: LmParameters>(p: &P, g: &[f64; MAX_PARAMS], i: usize) -> f64 {
    let (lo, hi) = p.bounds(i);
    let v = p.values()[i];
    if (v <= lo && g[i] > 0.0) || (v >= hi && g[i] < 0.0) {
        0.0
    } else {
        g[i]
    }
}

/// Run LM on every problem. `evaluate(params, active)` returns the normal equations of
/// each problem at `params` (entries of inactive problems are ignored).
///
/// Two phases. The first runs under the relaxed constraints
/// ([`LmParameters::is_admissible_relaxed`]); a problem that ends inside the admissible set
/// is done (most are: the data of a real material conserve energy). A problem that ends
/// outside is mapped into the set ([`LmParameters::make_admissible`]) and solved again
/// from there with every step out of the set rejected, so it ends inside. Starting the
/// constrained phase at the mapped optimum keeps it off the far worse minima a path
/// along the boundary from a generic start reaches.
pub fn solve<P: LmParameters>(
    options: &LmOptions,
    initial: &[P],
    mut evaluate: impl FnMut(&[P], &[bool]) -> Vec<NormalEquations>,
) -> (Vec<P>, Vec<Summary>) {
    let (mut found, mut summaries) = solve_phase(options, initial, false, &mut evaluate);
    let outside: Vec<usize> = (0..found.len())
        .filter(|&i| !found[i].is_admissible())
        .collect();
    if outside.is_empty() {
        return (found, summaries);
    }
    let starts: Vec<P> = outside
        .iter()
        .map(|&i| {
            let mut p = found[i];
            p.make_admissible();
            p
        })
        .collect();
    let fixed = found.clone();
    let (again, again_summaries) =
        solve_phase(options, &starts, true, &mut |ps: &[P], active: &[bool]| {
            let mut all = fixed.clone();
            let mut all_active = vec![false; fixed.len()];
            for (j, &i) in outside.iter().enumerate() {
                all[i] = ps[j];
                all_active[i] = active[j];
            }
            let ne = evaluate(&all, &all_active);
            outside.iter().map(|&i| ne[i]).collect()
        });
    for (j, &i) in outside.iter().enumerate() {
        let first = summaries[i];
        let mut s = again_summaries[j];
        s.initial_cost = first.initial_cost;
        s.iterations += first.iterations;
        s.accepted_steps += first.accepted_steps;
        s.rejected_steps += first.rejected_steps;
        s.non_finite_steps += first.non_finite_steps;
        s.inadmissible_steps += first.inadmissible_steps;
        found[i] = again[j];
        summaries[i] = s;
    }
    (found, summaries)
}

/// One phase of [`solve`]: `strict` rejects every step out of the admissible set;
/// otherwise steps that leave the relaxed set from inside it are rejected.
fn solve_phase<P: LmParameters>(
    options: &LmOptions,
    initial: &[P],
    strict: bool,
    evaluate: &mut impl FnMut(&[P], &[bool]) -> Vec<NormalEquations>,
) -> (Vec<P>, Vec<Summary>) {
    let n_problems = initial.len();
    let mut start: Vec<P> = initial.to_vec();
    for p in &mut start {
        p.clamp();
    }
    let all = vec![true; n_problems];
    let first = evaluate(&start, &all);
    let mut states: Vec<State<P>> = start
        .iter()
        .zip(first)
        .map(|(p, ne)| {
            let finite = ne.cost.is_finite();
            State {
                params: *p,
                ne,
                radius: options.initial_trust_region_radius,
                decrease_factor: 2.0,
                summary: Summary {
                    initial_cost: ne.cost,
                    final_cost: ne.cost,
                    iterations: 0,
                    accepted_steps: 0,
                    rejected_steps: 0,
                    non_finite_steps: usize::from(!finite),
                    inadmissible_steps: 0,
                    stop: if ne.samples == 0 {
                        StopReason::NoData
                    } else if ne.cost == 0.0 {
                        StopReason::CostZero
                    } else {
                        StopReason::MaxIterationsReached
                    },
                },
                done: ne.samples == 0 || ne.cost == 0.0 || !finite,
                candidate: None,
            }
        })
        .collect();

    for _ in 0..options.max_iterations {
        for s in states.iter_mut().filter(|s| !s.done) {
            propose(options, s, strict);
        }
        let active: Vec<bool> = states.iter().map(|s| s.candidate.is_some()).collect();
        if !active.iter().any(|&a| a) {
            break;
        }
        let candidates: Vec<P> = states
            .iter()
            .map(|s| s.candidate.map_or(s.params, |c| c.0))
            .collect();
        let evaluated = evaluate(&candidates, &active);
        for (s, ne) in states.iter_mut().zip(evaluated) {
            if let Some((cand, predicted)) = s.candidate.take() {
                judge(options, s, cand, predicted, ne);
            }
        }
    }
    for s in &mut states {
        s.summary.final_cost = s.ne.cost;
    }
    states.into_iter().map(|s| (s.params, s.summary)).unzip()
}

/// Compute the next candidate of one problem, or stop it.
pub(crate) fn propose<P: LmParameters>(options: &LmOptions, s: &mut State<P>, strict: bool) {
    let n = s.params.count();
    let g = s.ne.jtr;
    let max_grad = (0..n)
        .map(|i| (2.0 * projected_gradient(&s.params, &g, i)).abs())
        .fold(0.0, f64::max);
    if max_grad <= options.gradient_tolerance {
        s.summary.stop = StopReason::GradientBelowTolerance;
        s.done = true;
        return;
    }
    loop {
        let mut a = s.ne.jtj;
        for i in 0..n {
            let d = s.ne.jtj[i][i].clamp(options.min_diagonal, options.max_diagonal);
            a[i][i] += d / s.radius;
        }
        let rhs: Vec<f64> = (0..n).map(|i| -g[i]).collect();
        let step = cholesky_solve(&a, &rhs, n);
        let mut cand = s.params;
        let ok = match step {
            Some(delta) => {
                for i in 0..n {
                    cand.values_mut()[i] += delta[i];
                }
                cand.clamp();
                cand.is_finite()
            }
            None => false,
        };
        if !ok {
            // Guard: a singular or non-finite step counts as a rejection.
            s.summary.non_finite_steps += 1;
            if !reject(options, s) {
                return;
            }
            continue;
        }
        let leaves = if strict {
            !cand.is_admissible()
        } else {
            !cand.is_admissible_relaxed() && s.params.is_admissible_relaxed()
        };
        if leaves {
            s.summary.inadmissible_steps += 1;
            if !reject(options, s) {
                return;
            }
            continue;
        }
        let mut step_norm = 0.0;
        let mut param_norm = 0.0;
        let mut delta = [0.0; MAX_PARAMS];
        for i in 0..n {
            delta[i] = cand.values()[i] - s.params.values()[i];
            step_norm += delta[i] * delta[i];
            param_norm += s.params.values()[i] * s.params.values()[i];
        }
        let (step_norm, param_norm) = (step_norm.sqrt(), param_norm.sqrt());
        if step_norm <= options.parameter_tolerance * (param_norm + options.parameter_tolerance) {
            s.summary.stop = StopReason::StepBelowParameterTolerance;
            s.done = true;
            return;
        }
        // Predicted decrease of the quadratic model: -(2 δᵀg + δᵀHδ).
        let mut quad = 0.0;
        let mut lin = 0.0;
        for i in 0..n {
            lin += delta[i] * g[i];
            for j in 0..n {
                quad += delta[i] * s.ne.jtj[i][j] * delta[j];
            }
        }
        let predicted = -(2.0 * lin + quad);
        if predicted <= options.cost_precision * s.ne.cost {
            s.summary.stop = StopReason::PredictedDecreaseBelowCostPrecision;
            s.done = true;
            return;
        }
        s.candidate = Some((cand, predicted));
        return;
    }
}

/// Shrink the trust region after a rejected step; false when the problem stopped.
pub(crate) fn reject<P>(options: &LmOptions, s: &mut State<P>) -> bool {
    s.summary.rejected_steps += 1;
    s.radius /= s.decrease_factor;
    s.decrease_factor *= 2.0;
    if s.radius < options.min_trust_region_radius {
        s.summary.stop = StopReason::TrustRegionBelowMinimum;
        s.done = true;
        return false;
    }
    true
}

/// Accept or reject an evaluated candidate.
pub(crate) fn judge<P: LmParameters>(
    options: &LmOptions,
    s: &mut State<P>,
    cand: P,
    predicted: f64,
    ne: NormalEquations,
) {
    s.summary.iterations += 1;
    if !ne.cost.is_finite() || !ne.jtr.iter().all(|v| v.is_finite()) {
        s.summary.non_finite_steps += 1;
        reject(options, s);
        return;
    }
    let actual = s.ne.cost - ne.cost;
    let rho = if predicted > 0.0 {
        actual / predicted
    } else {
        -1.0
    };
    if actual > 0.0 && rho > options.min_relative_decrease {
        let old_cost = s.ne.cost;
        s.params = cand;
        s.ne = ne;
        s.summary.accepted_steps += 1;
        let factor = (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
        s.radius = (s.radius / factor).min(options.max_trust_region_radius);
        s.decrease_factor = 2.0;
        if ne.cost == 0.0 {
            s.summary.stop = StopReason::CostZero;
            s.done = true;
        } else if actual < options.function_tolerance * old_cost {
            s.summary.stop = StopReason::CostChangeBelowFunctionTolerance;
            s.done = true;
        }
    } else {
        reject(options, s);
    }
}

/// Solve `(a) x = b` for a small symmetric positive definite `a` (Cholesky); None if
/// not positive definite or not finite.
pub fn cholesky_solve(
    a: &[[f64; MAX_PARAMS]; MAX_PARAMS],
    b: &[f64],
    n: usize,
) -> Option<[f64; MAX_PARAMS]> {
    let mut l = [[0.0; MAX_PARAMS]; MAX_PARAMS];
    for i in 0..n {
        for j in 0..=i {
            let mut sum = a[i][j];
            for k in 0..j {
                sum -= l[i][k] * l[j][k];
            }
            if i == j {
                if sum.is_nan() || sum <= 0.0 || !sum.is_finite() {
                    return None;
                }
                l[i][i] = sum.sqrt();
            } else {
                l[i][j] = sum / l[j][j];
            }
        }
    }
    let mut y = [0.0; MAX_PARAMS];
    for i in 0..n {
        let mut sum = b[i];
        for k in 0..i {
            sum -= l[i][k] * y[k];
        }
        y[i] = sum / l[i][i];
    }
    let mut x = [0.0; MAX_PARAMS];
    for i in (0..n).rev() {
        let mut sum = y[i];
        for k in i + 1..n {
            sum -= l[k][i] * x[k];
        }
        x[i] = sum / l[i][i];
    }
    x[..n].iter().all(|v| v.is_finite()).then_some(x)
}

/// Gauss–Newton sums of one channel of one cluster, with the per-lumitexel mean
/// weighting of the seed: every sample of texel `t` has weight `1 / n_t`, so
/// `cost = sum_t mean_s e_s²`, `jtj = sum w J_sᵀ J_s`, `jtr = sum w J_sᵀ e_s`
/// with `e_s = f_r cos_i - r`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalEquations {
    pub cost: f64,
    /// Symmetric, the first `count × count` block is used.
    pub jtj: [[f64; MAX_PARAMS]; MAX_PARAMS],
    pub jtr: [f64; MAX_PARAMS],
    /// Samples that entered the sums.
    pub samples: u64,
}

impl Default for NormalEquations {
    fn default() -> Self {
        NormalEquations {
            cost: 0.0,
            jtj: [[0.0; MAX_PARAMS]; MAX_PARAMS],
            jtr: [0.0; MAX_PARAMS],
            samples: 0,
        }
    }
}

impl NormalEquations {
    /// Fill the lower triangle of `jtj` from the upper one (kernels sum only i ≤ j).
    pub fn symmetrise(&mut self) {
        for i in 0..MAX_PARAMS {
            for j in 0..i {
                self.jtj[i][j] = self.jtj[j][i];
            }
        }
    }

    pub fn add(&mut self, other: &NormalEquations) {
        self.cost += other.cost;
        self.samples += other.samples;
        for i in 0..MAX_PARAMS {
            self.jtr[i] += other.jtr[i];
            for j in 0..MAX_PARAMS {
                self.jtj[i][j] += other.jtj[i][j];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::lafortune::ChannelParams;
    use crate::model::lafortune::MAX_PARAMS as CHANNEL;
    use crate::model::lafortune::{model_and_gradient, SampleGeometry};

    /// Normal equations of a problem given as (geometry, target) pairs, weight 1.
    fn sums(p: &ChannelParams, data: &[(SampleGeometry, f64)]) -> NormalEquations {
        let mut ne = NormalEquations::default();
        let mut grad = [0.0; CHANNEL];
        let n = p.count();
        for (g, r) in data {
            let e = model_and_gradient(p, g, &mut grad) - r;
            ne.cost += e * e;
            ne.samples += 1;
            for i in 0..n {
                ne.jtr[i] += grad[i] * e;
                for j in 0..n {
                    ne.jtj[i][j] += grad[i] * grad[j];
                }
            }
        }
        ne
    }

    fn dataset(truth: &ChannelParams) -> Vec<(SampleGeometry, f64)> {
        let mut out = Vec::new();
        for a in 0..20 {
            for b in 0..20 {
                let ti = 0.05 + 1.4 * a as f64 / 20.0;
                let to = 0.05 + 1.4 * b as f64 / 20.0;
                let wi = [ti.sin(), 0.0, ti.cos()];
                let phi = 3.0 * b as f64 / 20.0;
                let wo = [-to.sin() * phi.cos(), to.sin() * phi.sin(), to.cos()];
                let g = SampleGeometry::from_local(wi, wo);
                out.push((g, crate::model::lafortune::model(truth, &g)));
            }
        }
        out
    }

    #[test]
    fn recovers_a_lobe_and_reports_why_it_stopped() {
        let mut truth = ChannelParams {
            ggx: false,
            lobes: 1,
            p: [0.0; CHANNEL],
        };
        truth.p[..4].copy_from_slice(&[0.4, -1.02, 0.98, 30.0]);
        let data = dataset(&truth);
        let mut start = truth;
        start.p[..4].copy_from_slice(&[0.2, -1.0, 1.0, 10.0]);
        let (found, summary) = solve(&LmOptions::default(), &[start], |ps, _| {
            ps.iter().map(|p| sums(p, &data)).collect()
        });
        let s = summary[0];
        assert!(s.final_cost < 1e-20 * s.initial_cost.max(1.0), "{s:?}");
        for i in 0..4 {
            assert!(
                (found[0].p[i] - truth.p[i]).abs() < 1e-6 * truth.p[i].abs(),
                "{:?}",
                found[0]
            );
        }
        assert_ne!(s.stop, StopReason::MaxIterationsReached);
        assert!(s.accepted_steps > 3);
    }

    #[test]
    fn a_coarse_cost_precision_stops_early_and_says_so() {
        let mut truth = ChannelParams {
            ggx: false,
            lobes: 1,
            p: [0.0; CHANNEL],
        };
        truth.p[..4].copy_from_slice(&[0.4, -1.02, 0.98, 30.0]);
        // Noisy targets: the minimum cost is not zero, so near it the predicted decrease
        // becomes small against the cost.
        let data: Vec<_> = dataset(&truth)
            .into_iter()
            .enumerate()
            .map(|(i, (g, v))| (g, v * (1.0 + 0.05 * (i as f64 * 1.7).sin())))
            .collect();
        let mut start = truth;
        start.p[..4].copy_from_slice(&[0.2, -1.0, 1.0, 10.0]);
        let run = |precision: f64| {
            let options = LmOptions {
                cost_precision: precision,
                ..Default::default()
            };
            solve(&options, &[start], |ps, _| {
                ps.iter().map(|p| sums(p, &data)).collect()
            })
            .1[0]
        };
        let exact = run(0.0);
        let coarse = run(1e-3);
        assert_eq!(
            coarse.stop,
            StopReason::PredictedDecreaseBelowCostPrecision,
            "{coarse:?}"
        );
        assert!(coarse.iterations < exact.iterations, "{coarse:?} {exact:?}");
        assert!(coarse.final_cost < 1e-2 * coarse.initial_cost, "{coarse:?}");
    }

    /// Samples of a lobe that reflects far more than it receives: LM must end inside the
    /// admissible set (energy conserved), from a start outside it too.
    #[test]
    fn fits_stay_admissible_when_the_data_are_not() {
        let mut truth = ChannelParams {
            ggx: false,
            lobes: 1,
            p: [0.0; CHANNEL],
        };
        // Peak 1.2^400 ≈ 3e31, albedo far above 1.
        truth.p[1] = -1.2;
        truth.p[2] = 1.0;
        truth.p[3] = 400.0;
        assert!(!truth.is_admissible());
        let data: Vec<(SampleGeometry, f64)> = dataset(&truth)
            .into_iter()
            .filter(|(_, v)| v.is_finite() && *v < 1e5)
            .collect();
        for (cxy, n) in [(-1.05, 60.0), (-1.0, 20.0)] {
            let mut start = truth;
            start.p[1] = cxy;
            start.p[3] = n;
            let (found, summary) = solve(&LmOptions::default(), &[start], |ps, _| {
                ps.iter().map(|p| sums(p, &data)).collect()
            });
            assert!(found[0].is_admissible(), "{:?}", found[0]);
            assert!(found[0].max_albedo() <= 1.0, "{:?}", found[0]);
            assert!(summary[0].final_cost.is_finite(), "{:?}", summary[0]);
        }
        // The peak bound is what it says: a lobe of peak just under 1e6 passes it.
        let mut edge = truth;
        edge.p[1] = -1.5;
        edge.p[3] = (crate::model::lafortune::MAX_LOBE_PEAK.ln() / 1.5f64.ln()) * 0.999;
        assert!(edge.peak_is_bounded());
        edge.p[3] *= 1.01;
        assert!(!edge.peak_is_bounded());
    }

    #[test]
    fn box_constraints_hold_and_non_finite_costs_are_rejected() {
        // Targets that want a negative albedo: the fit must stop at rho_d = 0.
        let mut truth = ChannelParams {
            ggx: false,
            lobes: 0,
            p: [0.0; CHANNEL],
        };
        truth.p[0] = -0.3;
        let data = dataset(&truth);
        let mut start = truth;
        start.p[0] = 0.5;
        let (found, summary) = solve(&LmOptions::default(), &[start], |ps, _| {
            ps.iter().map(|p| sums(p, &data)).collect()
        });
        assert_eq!(found[0].p[0], 0.0);
        assert!(summary[0].final_cost < summary[0].initial_cost);

        // An evaluator that returns NaN for the first two candidates: those steps are
        // rejected and the solver still converges.
        let mut truth = ChannelParams {
            ggx: false,
            lobes: 0,
            p: [0.0; CHANNEL],
        };
        truth.p[0] = 0.8;
        let data = dataset(&truth);
        let mut start = truth;
        start.p[0] = 0.1;
        let mut calls = 0;
        let (found, summary) = solve(&LmOptions::default(), &[start], |ps, _| {
            calls += 1;
            ps.iter()
                .map(|p| {
                    let mut ne = sums(p, &data);
                    if (2..=3).contains(&calls) {
                        ne.cost = f64::NAN;
                    }
                    ne
                })
                .collect()
        });
        assert_eq!(summary[0].non_finite_steps, 2, "{:?}", summary[0]);
        assert_eq!(summary[0].rejected_steps, 2);
        assert!((found[0].p[0] - 0.8).abs() < 1e-9, "{:?}", found[0]);
    }

    #[test]
    fn singular_normal_equations_are_damped_not_fatal() {
        // A lobe that is clamped to zero on every sample has an all-zero Jacobian block:
        // JᵀJ is singular, the diagonal floor keeps the damped system solvable.
        let mut truth = ChannelParams {
            ggx: false,
            lobes: 0,
            p: [0.0; CHANNEL],
        };
        truth.p[0] = 0.5;
        let data = dataset(&truth);
        let mut start = ChannelParams {
            ggx: false,
            lobes: 1,
            p: [0.0; CHANNEL],
        };
        start.p[..4].copy_from_slice(&[0.1, 1.0, -1.0, 5.0]); // base < 0 for all samples
        let (found, summary) = solve(&LmOptions::default(), &[start], |ps, _| {
            ps.iter().map(|p| sums(p, &data)).collect()
        });
        assert!(
            (found[0].p[0] - 0.5).abs() < 1e-9,
            "{:?} {:?}",
            found[0],
            summary[0]
        );
        assert!(found[0].is_finite());
    }

    #[test]
    fn cholesky_rejects_indefinite_matrices() {
        let mut a = [[0.0; MAX_PARAMS]; MAX_PARAMS];
        a[0][0] = 1.0;
        a[1][1] = -1.0;
        assert!(cholesky_solve(&a, &[1.0, 1.0], 2).is_none());
        a[1][1] = 4.0;
        let x = cholesky_solve(&a, &[1.0, 2.0], 2).unwrap();
        assert_eq!(&x[..2], &[1.0, 0.5]);
    }
}
