//! What every evaluation plot shares: its colours and how a plotters error becomes an `anyhow` one.

use plotters::style::RGBColor;

/// Series colours, in order.
pub(crate) const PALETTE: [RGBColor; 6] = [
    RGBColor(30, 90, 200),
    RGBColor(30, 160, 60),
    RGBColor(200, 120, 0),
    RGBColor(150, 50, 180),
    RGBColor(0, 150, 160),
    RGBColor(120, 120, 120),
];

/// A plotters error (its types borrow the backend) as an owned error.
pub(crate) fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}
