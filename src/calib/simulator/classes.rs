//! Classes of devices and sessions, drawn from a seed, for judging a fit on the shapes of error
//! curve that real MEMS gyros show and on the sessions real rate tables run.
//!
//! A [`Scenario`] is a device and the session plan run on it, both drawn from one device seed;
//! the noise seed of the plan is left to the caller, so that one device can be run twice with
//! fresh noise (fit on one session, judge on the other).
//!
//! Sizes follow the paper's device, whose errors reach about 0.5 deg/s at 300 deg/s (0.17% of
//! full scale): every nonlinear term is sized by its error at the session's full-scale rate,
//! 0.05% to 0.3% of it. Sessions: full scale ±125 to ±2000 deg/s, steps of 5 to 50 deg/s (41 to
//! 201 rates an axis: a session of fewer rates cannot resolve a curve of several segments), 200 to 500 samples a step, white noise of 0.1 to 0.5 deg/s a sample.

use super::device::DeviceModel;
use super::nonlinearity::{NonlinearTerm, Nonlinearity};
use super::paper::table2_lines;
use super::rng::Xoshiro256StarStar;
use super::session::SessionPlan;
use serde::{Deserialize, Serialize};

/// Substream of the device seed for the class draws, distinct from [`DeviceModel::random`]'s.
const CLASS_STREAM: u64 = 4;

/// Output resolution of the quantised class: a 16-bit output over ±1000 deg/s.
pub const QUANTISED_LSB_DPS: f64 = 0.0305;

/// The shapes of error curve a scenario can have.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DeviceClass {
    /// Table 1 coefficients and the continuous curve built from Table 2
    /// ([`table2_curve`](super::paper::table2_curve)),
    /// rates ±300.
    Paper,
    /// Table 1 coefficients and Table 2 read literally ([`table2_lines`]): no error over the
    /// uncovered [-50, 60], so the error jumps by about 0.08 deg/s at its ends; rates ±300.
    Table2Literal,
    /// A dead zone of 0.02 to 0.2 deg/s (below every step, so only the zero-rate step is in it)
    /// beside a mild cubic term.
    DeadZone,
    /// A different scale error above and below zero (a kink at zero), 0.02% to 0.15% each.
    Asymmetry,
    /// `c3 w^3`.
    Cubic,
    /// `fs tanh(w / fs)`.
    Tanh,
    /// Each of cubic, tanh, asymmetry and a zero-rate step present with probability 1/2 (at
    /// least one), as [`DeviceModel::random`] mixes its terms.
    Mixture,
    /// A mixture, with outputs quantised to [`QUANTISED_LSB_DPS`].
    Quantised,
}

impl DeviceClass {
    pub const ALL: [DeviceClass; 8] = [
        DeviceClass::Paper,
        DeviceClass::Table2Literal,
        DeviceClass::DeadZone,
        DeviceClass::Asymmetry,
        DeviceClass::Cubic,
        DeviceClass::Tanh,
        DeviceClass::Mixture,
        DeviceClass::Quantised,
    ];

    /// The class's name as the CLI spells it.
    pub fn name(self) -> &'static str {
        match self {
            DeviceClass::Paper => "paper",
            DeviceClass::Table2Literal => "table2-literal",
            DeviceClass::DeadZone => "dead-zone",
            DeviceClass::Asymmetry => "asymmetry",
            DeviceClass::Cubic => "cubic",
            DeviceClass::Tanh => "tanh",
            DeviceClass::Mixture => "mixture",
            DeviceClass::Quantised => "quantised",
        }
    }

    /// The device and session plan of this class drawn from `device_seed`, with noise seed 1.
    pub fn scenario(self, device_seed: u64) -> Scenario {
        let mut rng = Xoshiro256StarStar::for_stream(device_seed, CLASS_STREAM);
        let paper_range = matches!(self, DeviceClass::Paper | DeviceClass::Table2Literal);
        let (full_scale, step) = if paper_range {
            (300.0, pick(&mut rng, &[5.0, 10.0, 15.0]))
        } else {
            let full_scale = pick(&mut rng, &[125.0, 250.0, 300.0, 500.0, 1000.0, 2000.0]);
            let steps: Vec<f64> = [5.0, 10.0, 20.0, 25.0, 50.0]
                .into_iter()
                .filter(|s| (40.0..=200.0).contains(&(2.0 * full_scale / s)))
                .collect();
            (full_scale, pick(&mut rng, &steps))
        };
        let count = (full_scale / step).round() as i64;
        let plan = SessionPlan {
            rates_dps: (-count..=count).map(|i| i as f64 * step).collect(),
            samples_per_step: 200 + (rng.next_u64() % 301) as usize,
            noise_dps: rng.uniform(0.1, 0.5),
            lsb_dps: (self == DeviceClass::Quantised).then_some(QUANTISED_LSB_DPS),
            seed: 1,
            ..SessionPlan::default()
        };
        let device = match self {
            DeviceClass::Paper => DeviceModel::paper(),
            DeviceClass::Table2Literal => {
                let lines = Nonlinearity::new(vec![NonlinearTerm::Lines {
                    lines: table2_lines(),
                }]);
                DeviceModel {
                    nonlinearity: [lines.clone(), lines.clone(), lines],
                    ..DeviceModel::paper_linear()
                }
            }
            _ => {
                let linear = DeviceModel::random_linear(&mut rng);
                let nonlinearity =
                    [(); 3].map(|_| Nonlinearity::new(self.terms(&mut rng, full_scale)));
                DeviceModel {
                    nonlinearity,
                    ..linear
                }
            }
        };
        Scenario {
            class: self,
            device_seed,
            device,
            plan,
        }
    }

    /// The nonlinear terms of one axis of a drawn class.
    fn terms(self, rng: &mut Xoshiro256StarStar, full_scale: f64) -> Vec<NonlinearTerm> {
        let size = |rng: &mut Xoshiro256StarStar| signed(rng, 5e-4, 3e-3) * full_scale;
        let cubic = |rng: &mut Xoshiro256StarStar| NonlinearTerm::Cubic {
            c3: size(rng) / full_scale.powi(3),
        };
        let tanh = |rng: &mut Xoshiro256StarStar| NonlinearTerm::Tanh {
            full_scale_dps: tanh_scale_losing(rng.uniform(5e-4, 3e-3) * full_scale, full_scale),
        };
        let asymmetry = |rng: &mut Xoshiro256StarStar| NonlinearTerm::Asymmetry {
            positive: signed(rng, 2e-4, 1.5e-3),
            negative: signed(rng, 2e-4, 1.5e-3),
        };
        let zero_step = |rng: &mut Xoshiro256StarStar| NonlinearTerm::ZeroStep {
            size_dps: signed(rng, 0.02, 0.1),
        };
        match self {
            DeviceClass::Paper | DeviceClass::Table2Literal => Vec::new(),
            DeviceClass::DeadZone => vec![
                NonlinearTerm::DeadZone {
                    threshold_dps: rng.uniform(0.02, 0.2),
                },
                NonlinearTerm::Cubic {
                    c3: signed(rng, 1e-4, 5e-4) * full_scale / full_scale.powi(3),
                },
            ],
            DeviceClass::Asymmetry => vec![asymmetry(rng)],
            DeviceClass::Cubic => vec![cubic(rng)],
            DeviceClass::Tanh => vec![tanh(rng)],
            DeviceClass::Mixture | DeviceClass::Quantised => {
                let mut terms = Vec::new();
                while terms.is_empty() {
                    if rng.next_f64() < 0.5 {
                        terms.push(cubic(rng));
                    }
                    if rng.next_f64() < 0.5 {
                        terms.push(tanh(rng));
                    }
                    if rng.next_f64() < 0.5 {
                        terms.push(asymmetry(rng));
                    }
                    if rng.next_f64() < 0.5 {
                        terms.push(zero_step(rng));
                    }
                }
                terms
            }
        }
    }
}

impl std::str::FromStr for DeviceClass {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        DeviceClass::ALL
            .into_iter()
            .find(|c| c.name() == text)
            .ok_or_else(|| {
                let names: Vec<&str> = DeviceClass::ALL.iter().map(|c| c.name()).collect();
                format!("{text:?}: expected one of {}", names.join(", "))
            })
    }
}

/// A device of a class and the session plan run on it.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub class: DeviceClass,
    pub device_seed: u64,
    pub device: DeviceModel,
    pub plan: SessionPlan,
}

impl Scenario {
    /// The scenario's plan with noise seed `seed`.
    pub fn session(&self, seed: u64) -> SessionPlan {
        SessionPlan {
            seed,
            ..self.plan.clone()
        }
    }
}

fn pick(rng: &mut Xoshiro256StarStar, values: &[f64]) -> f64 {
    values[(rng.next_u64() % values.len() as u64) as usize]
}

fn signed(rng: &mut Xoshiro256StarStar, lo: f64, hi: f64) -> f64 {
    let magnitude = rng.uniform(lo, hi);
    if rng.next_u64() >> 63 == 0 {
        magnitude
    } else {
        -magnitude
    }
}

/// The `fs` of `fs tanh(w / fs)` whose output falls `loss` short at `w = full_scale`: the loss
/// `w - fs tanh(w / fs)` falls as `fs` grows, so bisection on `ln fs` finds it.
fn tanh_scale_losing(loss: f64, full_scale: f64) -> f64 {
    let loss_at = |fs: f64| full_scale - fs * (full_scale / fs).tanh();
    let (mut lo, mut hi) = (full_scale.ln() - 2.0, full_scale.ln() + 12.0);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if loss_at(mid.exp()) > loss {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (0.5 * (lo + hi)).exp()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::axis::Axis;

    #[test]
    fn classes_are_deterministic_and_named_both_ways() {
        for class in DeviceClass::ALL {
            assert_eq!(class.scenario(7), class.scenario(7));
            assert_eq!(class.name().parse::<DeviceClass>(), Ok(class));
        }
        assert!("linear".parse::<DeviceClass>().is_err());
    }

    #[test]
    fn sessions_span_the_ranges_steps_samples_and_noise_of_the_issue() {
        for class in DeviceClass::ALL {
            for seed in 0..40 {
                let s = class.scenario(seed);
                s.device.validate().unwrap();
                s.plan.validate().unwrap();
                let rates = &s.plan.rates_dps;
                let full_scale = rates.last().copied().unwrap();
                assert_eq!(rates[0], -full_scale);
                assert!((125.0..=2000.0).contains(&full_scale), "{full_scale}");
                let step = rates[1] - rates[0];
                assert!((5.0..=50.0).contains(&step), "{step}");
                assert!((41..=201).contains(&rates.len()), "{}", rates.len());
                assert!((200..=500).contains(&s.plan.samples_per_step));
                assert!((0.1..0.5).contains(&s.plan.noise_dps));
                assert_eq!(
                    s.plan.lsb_dps.is_some(),
                    class == DeviceClass::Quantised,
                    "{class:?}"
                );
                // Every term is sized to at most 0.3% of full scale (the asymmetry 0.15% a
                // side, the zero step 0.1 deg/s, the dead zone 0.2 deg/s plus its cubic).
                for axis in Axis::ALL {
                    for w in [-full_scale, full_scale] {
                        let e = s.device.error_curve(axis, w).abs();
                        assert!(e <= 0.0065 * full_scale + 0.2, "{class:?} {seed}: {e}");
                    }
                }
            }
        }
    }

    #[test]
    fn tanh_scale_loses_the_asked_amount_at_full_scale() {
        for (loss, full_scale) in [(0.5, 300.0), (0.06, 125.0), (6.0, 2000.0)] {
            let fs = tanh_scale_losing(loss, full_scale);
            let got = full_scale - fs * (full_scale / fs).tanh();
            assert!((got - loss).abs() < 1e-9 * full_scale, "{got} vs {loss}");
        }
    }

    #[test]
    fn the_literal_table2_error_jumps_at_the_ends_of_the_gap() {
        let s = DeviceClass::Table2Literal.scenario(1);
        let e = |w| s.device.error_curve(Axis::Z, w);
        // Row 5 at -50: 0.00139 * -50 - 0.01476; row 4 at 60: 0.00138 * 60 - 0.0057.
        assert!((e(-50.0) + 0.08426).abs() < 1e-9);
        assert_eq!(e(-49.0), 0.0);
        assert_eq!(e(59.0), 0.0);
        assert!((e(60.0) - 0.0771).abs() < 1e-9);
    }
}
