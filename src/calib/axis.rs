use serde::{Deserialize, Serialize};
use std::fmt;

/// One of the three sensitive axes, in the device frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub const ALL: [Axis; 3] = [Axis::X, Axis::Y, Axis::Z];

    /// Position of the axis in a `[x, y, z]` vector.
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Axis::X => "x",
            Axis::Y => "y",
            Axis::Z => "z",
        }
    }

    /// Accepts `x`, `y`, `z` in any case.
    pub fn from_name(name: &str) -> Option<Axis> {
        match name.as_bytes() {
            [b'x' | b'X'] => Some(Axis::X),
            [b'y' | b'Y'] => Some(Axis::Y),
            [b'z' | b'Z'] => Some(Axis::Z),
            _ => None,
        }
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}
