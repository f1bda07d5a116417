use super::axis::Axis;

/// One raw sample of a session: what a rate table and the unit under test record at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// The turntable axis excited, in the device frame.
    pub axis: Axis,
    /// Commanded table rate, deg/s.
    pub rate_dps: f64,
    /// Raw gyro output `[gx, gy, gz]`, deg/s.
    pub gyro: [f64; 3],
    /// Time since the start of the session, s.
    pub t_s: Option<f64>,
    /// Unit temperature, degrees Celsius.
    pub temp_c: Option<f64>,
}
