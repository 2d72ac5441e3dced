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
#[error("{0:?} is not an adult shoe size (its last would be {1:.1} cm; 20–35 cm is accepted)")]
pub struct BadShoeSize(pub ShoeSize, pub f64);

const INCH_M: f64 = 0.0254;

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
        assert!(ShoeSize::Eu(4.0).last_length_m().is_err());
        assert!(ShoeSize::Uk(f64::NAN).last_length_m().is_err());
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
