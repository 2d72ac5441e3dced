//! Shoe sizes as lengths, for the metric scale of a reconstruction from photos of a shoe.
//!
//! Each system measures the *last* (the form the shoe is built on), not the shoe: the shoe's
//! outside, toe to heel, is longer by its sole's overhang, 1–2 cm, so a length measured on the
//! shoe itself is the better scale. The tables (one formula each, the adult scales):
//!
//! | system | last length |
//! |---|---|
//! | EU (Paris points) | size × ⅔ cm |
//! | UK (barleycorns) | (size + 25) ⁄ 3 inches |
//! | US men's | (size + 24) ⁄ 3 inches (UK + 1) |
//! | US women's | (size + 23) ⁄ 3 inches (UK + 2) |

/// A shoe size in one of the systems of the module's table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ShoeSize {
    /// Continental European (Paris points), e.g. 42.
    Eu(f64),
    /// British adult, e.g. 8.
    Uk(f64),
    /// US men's, e.g. 9.
    UsMen(f64),
    /// US women's, e.g. 10.
    UsWomen(f64),
}

/// A size that names no adult shoe.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0} is not an adult shoe size (its last would be {1:.1} cm; 20–35 cm is accepted)")]
pub struct BadShoeSize(pub ShoeSize, pub f64);

const INCH_M: f64 = 0.0254;

/// How much longer a shoe is than its last, toe to heel on the outside: the middle of the 1–2 cm
/// a sole overhangs. A size says the last; the keypoints a person clicks are on the shoe.
pub const SOLE_OVERHANG_M: f64 = 0.015;

/// A shoe's length as a person writes it: "27 cm", "270mm", "0.27 m", "10.6 in", or a shoe size
/// ("EU 42", "US men's 9"), taken as its last plus [`SOLE_OVERHANG_M`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ShoeLength {
    /// Measured on the shoe, metres.
    Measured(f64),
    /// A shoe size.
    Size(ShoeSize),
}

/// A length that names no shoe.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BadShoeLength {
    /// Neither a length with its unit nor a size.
    #[error(
        "{0:?} is neither a length (\"27 cm\", \"270 mm\", \"10.6 in\") nor a shoe size (\"EU 42\", \"UK 8\", \"US men 9\", \"US women 10\")"
    )]
    Unreadable(String),
    /// A length no shoe has.
    #[error("{0:.1} cm is not a shoe's length (5–60 cm is accepted)")]
    OutOfRange(f64),
    /// A size no adult shoe has.
    #[error(transparent)]
    Size(#[from] BadShoeSize),
}

impl ShoeLength {
    /// Reads a length with its unit (mm, cm, m, in, inch, inches, ″) or a shoe size.
    pub fn parse(text: &str) -> Result<Self, BadShoeLength> {
        let lower = text.trim().to_ascii_lowercase();
        let split = lower
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(lower.len());
        let (number, unit) = lower.split_at(split);
        let metres_per_unit = match unit.trim() {
            "mm" => Some(0.001),
            "cm" => Some(0.01),
            "m" => Some(1.0),
            "in" | "inch" | "inches" | "\"" | "″" => Some(INCH_M),
            _ => None,
        };
        match (number.parse::<f64>(), metres_per_unit) {
            (Ok(value), Some(unit)) => Ok(Self::Measured(value * unit)),
            _ => ShoeSize::parse(text)
                .map(Self::Size)
                .ok_or_else(|| BadShoeLength::Unreadable(text.to_owned())),
        }
    }

    /// The shoe's length toe to heel, metres.
    pub fn metres(self) -> Result<f64, BadShoeLength> {
        match self {
            Self::Measured(m) if (0.05..=0.6).contains(&m) => Ok(m),
            Self::Measured(m) => Err(BadShoeLength::OutOfRange(m * 100.0)),
            Self::Size(size) => Ok(size.last_length_m()? + SOLE_OVERHANG_M),
        }
    }
}

impl std::fmt::Display for ShoeSize {
    /// As people write it: "EU 42", "UK 8", "US men 9", "US women 10.5".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Eu(s) => write!(f, "EU {s}"),
            Self::Uk(s) => write!(f, "UK {s}"),
            Self::UsMen(s) => write!(f, "US men {s}"),
            Self::UsWomen(s) => write!(f, "US women {s}"),
        }
    }
}

impl ShoeSize {
    /// The length of the size's last in metres.
    pub fn last_length_m(self) -> Result<f64, BadShoeSize> {
        let metres = match self {
            Self::Eu(s) => s * 2.0 / 3.0 / 100.0,
            Self::Uk(s) => (s + 25.0) / 3.0 * INCH_M,
            Self::UsMen(s) => (s + 24.0) / 3.0 * INCH_M,
            Self::UsWomen(s) => (s + 23.0) / 3.0 * INCH_M,
        };
        if (0.20..=0.35).contains(&metres) {
            Ok(metres)
        } else {
            Err(BadShoeSize(self, metres * 100.0))
        }
    }

    /// Parses "EU 42", "uk8", "US men 9", "us-women 10.5", "42 EU".
    pub fn parse(text: &str) -> Option<Self> {
        let lower = text
            .trim()
            .to_ascii_lowercase()
            .replace(['-', '_', '\''], " ");
        let number: String = lower
            .chars()
            .filter(|c| c.is_ascii_digit() || *c == '.')
            .collect();
        let size: f64 = number.parse().ok()?;
        let words: String = lower.chars().filter(|c| c.is_ascii_alphabetic()).collect();
        match words.as_str() {
            "eu" => Some(Self::Eu(size)),
            "uk" => Some(Self::Uk(size)),
            "usmen" | "usmens" | "usm" | "us" => Some(Self::UsMen(size)),
            "uswomen" | "uswomens" | "usw" => Some(Self::UsWomen(size)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_the_tables_lengths() {
        // EU 42: 28 cm; UK 8: 33 barleycorns = 11 in = 27.94 cm; US men's 9 = UK 8.
        assert!((ShoeSize::Eu(42.0).last_length_m().unwrap() - 0.28).abs() < 1e-12);
        assert!((ShoeSize::Uk(8.0).last_length_m().unwrap() - 0.2794).abs() < 1e-12);
        assert_eq!(
            ShoeSize::UsMen(9.0).last_length_m(),
            ShoeSize::Uk(8.0).last_length_m()
        );
        assert_eq!(
            ShoeSize::UsWomen(10.0).last_length_m(),
            ShoeSize::Uk(8.0).last_length_m()
        );
        assert_eq!(
            ShoeSize::Eu(4.0).last_length_m().unwrap_err().to_string(),
            "EU 4 is not an adult shoe size (its last would be 2.7 cm; 20–35 cm is accepted)"
        );
        assert!(ShoeSize::Uk(f64::NAN).last_length_m().is_err());
    }

    #[test]
    fn lengths_parse_with_their_units_and_sizes_add_the_overhang() {
        let m = |t: &str| ShoeLength::parse(t).and_then(ShoeLength::metres);
        assert_eq!(m("27cm"), Ok(0.27));
        assert_eq!(m(" 270 mm "), Ok(0.27));
        assert_eq!(m("0.27 m"), Ok(0.27));
        assert!((m("10 in").unwrap() - 0.254).abs() < 1e-12);
        assert!((m("EU 42").unwrap() - (0.28 + SOLE_OVERHANG_M)).abs() < 1e-12);
        assert!(matches!(m("27"), Err(BadShoeLength::Unreadable(_))));
        assert!(matches!(
            m("27 furlongs"),
            Err(BadShoeLength::Unreadable(_))
        ));
        assert!(matches!(m("3 m"), Err(BadShoeLength::OutOfRange(_))));
        assert!(matches!(m("EU 4"), Err(BadShoeLength::Size(_))));
        assert_eq!(
            m("nan cm").unwrap_err(),
            BadShoeLength::Unreadable("nan cm".into())
        );
    }

    #[test]
    fn sizes_parse_as_people_write_them() {
        assert_eq!(ShoeSize::parse("EU 42"), Some(ShoeSize::Eu(42.0)));
        assert_eq!(ShoeSize::parse("42 eu"), Some(ShoeSize::Eu(42.0)));
        assert_eq!(ShoeSize::parse("uk8"), Some(ShoeSize::Uk(8.0)));
        assert_eq!(ShoeSize::parse("US men's 9.5"), Some(ShoeSize::UsMen(9.5)));
        assert_eq!(
            ShoeSize::parse("us-women 10"),
            Some(ShoeSize::UsWomen(10.0))
        );
        assert_eq!(ShoeSize::parse("42"), None);
        assert_eq!(ShoeSize::parse("EU"), None);
        assert_eq!(ShoeSize::parse("mondo 270"), None);
    }
}
