use super::CliError;
use crate::calib::simulator::{
    self, DeviceClass, DeviceModel, NoiseFigures, SessionPlan, StaticPlan,
};
use crate::ingest::{self, CsvColumns};
use clap::{Args, ValueEnum};
use std::io::Write;

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// `paper`: Table 1 coefficients with the Table 2 error curve; `paper-linear`: Table 1 alone;
    /// `random`: a plausible device drawn from `--device-seed`.
    #[arg(long, value_enum, default_value_t = DeviceArg::Paper, conflicts_with = "class")]
    pub device: DeviceArg,
    /// A device class drawn from `--device-seed`, with its session plan (range, step, samples,
    /// noise, LSB), which `--rates`, `--samples`, `--noise` and `--lsb` override: paper,
    /// table2-literal, dead-zone, asymmetry, cubic, tanh, mixture, quantised.
    #[arg(long, value_parser = parse_class)]
    pub class: Option<DeviceClass>,
    /// Seed of the noise (and of the random device unless `--device-seed` is given).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub device_seed: Option<u64>,
    /// Commanded rates `FROM:TO:STEP`, deg/s [default: -300:300:10, or the class's].
    #[arg(long, allow_hyphen_values = true)]
    pub rates: Option<String>,
    /// Samples per step [default: 500, or the class's].
    #[arg(long)]
    pub samples: Option<usize>,
    /// White noise standard deviation per sample, deg/s [default: 0.1, or the class's].
    #[arg(long)]
    pub noise: Option<f64>,
    /// Quantisation step of the output, deg/s [default: none, or the class's].
    #[arg(long)]
    pub lsb: Option<f64>,
    /// Add a `t_s` column.
    #[arg(long)]
    pub time: bool,
    /// Add a `temp_c` column.
    #[arg(long)]
    pub temperature: bool,
    /// Decimals written per value: 5 resolves 0.00001 deg/s, four orders of magnitude below
    /// the default noise, as a logger would write it; `shortest` writes every value exactly.
    #[arg(long, default_value = "5", value_parser = parse_decimals)]
    pub decimals: Decimals,
    /// Write a static record of this many seconds instead of a rate-table session: rate 0,
    /// `t_s` at `--rate-hz`, the device's bias plus white noise (`--arw`), flicker noise
    /// (`--bias-instability`, a sum of Gauss-Markov processes) and rate random walk (`--rrw`).
    #[arg(long = "static", value_name = "SECONDS")]
    pub static_seconds: Option<f64>,
    /// Output rate of a static record, Hz.
    #[arg(long, default_value_t = 100.0, requires = "static_seconds")]
    pub rate_hz: f64,
    /// Angle random walk of a static record, deg/sqrt(h).
    #[arg(long, default_value_t = NoiseFigures::MEMS.arw_deg_per_sqrt_h, requires = "static_seconds")]
    pub arw: f64,
    /// Bias instability of a static record, deg/h.
    #[arg(long, default_value_t = NoiseFigures::MEMS.bias_instability_deg_per_h, requires = "static_seconds")]
    pub bias_instability: f64,
    /// Rate random walk of a static record, deg/h/sqrt(h).
    #[arg(long, default_value_t = NoiseFigures::MEMS.rrw_deg_per_h_sqrt_h, requires = "static_seconds")]
    pub rrw: f64,
}

#[derive(Clone, Copy, Debug)]
pub struct Decimals(Option<u8>);

fn parse_decimals(text: &str) -> Result<Decimals, String> {
    if text == "shortest" {
        return Ok(Decimals(None));
    }
    match text.parse::<u8>() {
        Ok(d) if d <= 15 => Ok(Decimals(Some(d))),
        _ => Err(format!("{text:?}: expected 0 to 15, or `shortest`")),
    }
}

fn parse_class(text: &str) -> Result<DeviceClass, String> {
    text.parse()
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum DeviceArg {
    Paper,
    PaperLinear,
    Random,
}

/// Parses `FROM:TO:STEP` into the rates it names, built from integers so that `-300:300:10`
/// gives exactly -300, -290, ..., 300.
pub fn parse_rates(text: &str) -> Result<Vec<f64>, CliError> {
    let usage = || {
        CliError::Usage(format!(
            "--rates {text:?}: expected FROM:TO:STEP in deg/s with STEP > 0 and FROM <= TO, e.g. -300:300:10"
        ))
    };
    let parts: Vec<f64> = text
        .split(':')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| usage())?;
    let [from, to, step] = parts[..] else {
        return Err(usage());
    };
    if !(from.is_finite() && to.is_finite() && step.is_finite() && step > 0.0 && from <= to) {
        return Err(usage());
    }
    let count = ((to - from) / step + 1e-9).floor();
    if count > 100_000.0 {
        return Err(CliError::Usage(format!(
            "--rates {text:?}: more than 100000 rates"
        )));
    }
    Ok((0..=count as i64).map(|i| from + i as f64 * step).collect())
}

pub fn run(args: &SimulateArgs, out: impl Write) -> Result<(), CliError> {
    let device_seed = args.device_seed.unwrap_or(args.seed);
    let (device, base) = match args.class {
        Some(class) => {
            let scenario = class.scenario(device_seed);
            (scenario.device, scenario.plan)
        }
        None => (
            match args.device {
                DeviceArg::Paper => DeviceModel::paper(),
                DeviceArg::PaperLinear => DeviceModel::paper_linear(),
                DeviceArg::Random => DeviceModel::random(device_seed),
            },
            SessionPlan::default(),
        ),
    };
    if let Some(seconds) = args.static_seconds {
        return write_static(args, &device, seconds, out);
    }
    let rates_dps = match &args.rates {
        Some(text) => parse_rates(text)?,
        None => base.rates_dps,
    };
    let samples_per_step = args.samples.unwrap_or(base.samples_per_step);
    if samples_per_step == 0 {
        return Err(CliError::Usage("--samples must be at least 1".into()));
    }
    let noise_dps = args.noise.unwrap_or(base.noise_dps);
    if !(noise_dps.is_finite() && noise_dps >= 0.0) {
        return Err(CliError::Usage(
            "--noise must be a non-negative number of deg/s".into(),
        ));
    }
    let lsb_dps = args.lsb.or(base.lsb_dps);
    if lsb_dps.is_some_and(|lsb| !(lsb.is_finite() && lsb > 0.0)) {
        return Err(CliError::Usage(
            "--lsb must be a positive number of deg/s".into(),
        ));
    }
    let plan = SessionPlan {
        rates_dps,
        samples_per_step,
        noise_dps,
        lsb_dps,
        temperature: args.temperature,
        time: args.time,
        seed: args.seed,
        ..SessionPlan::default()
    };
    let columns = CsvColumns {
        time: args.time,
        temperature: args.temperature,
        decimals: args.decimals.0,
    };
    // `write_csv` buffers and flushes its output itself.
    ingest::write_csv(out, simulator::simulate(&device, &plan), columns).map_err(CliError::Output)
}

/// A static record of the device's bias and the noise asked for, with `t_s`.
fn write_static(
    args: &SimulateArgs,
    device: &DeviceModel,
    seconds: f64,
    out: impl Write,
) -> Result<(), CliError> {
    let plan = StaticPlan {
        seconds,
        rate_hz: args.rate_hz,
        bias_dps: device.bias_dps,
        noise: NoiseFigures {
            arw_deg_per_sqrt_h: args.arw,
            bias_instability_deg_per_h: args.bias_instability,
            rrw_deg_per_h_sqrt_h: args.rrw,
        },
        seed: args.seed,
    };
    let samples = simulator::simulate_static(&plan).map_err(|e| CliError::Usage(e.to_string()))?;
    let columns = CsvColumns {
        time: true,
        temperature: false,
        decimals: args.decimals.0,
    };
    ingest::write_csv(out, samples, columns).map_err(CliError::Output)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_rate_schedule_has_61_exact_rates() {
        let rates = parse_rates("-300:300:10").unwrap();
        assert_eq!(rates.len(), 61);
        assert_eq!(rates[0], -300.0);
        assert_eq!(rates[30], 0.0);
        assert_eq!(rates[60], 300.0);
    }

    #[test]
    fn malformed_rate_schedules_are_refused() {
        for bad in ["", "1:2", "1:2:0", "3:1:1", "a:b:c", "1:2:3:4", "0:inf:1"] {
            assert!(parse_rates(bad).is_err(), "{bad}");
        }
    }
}
