//! Half-open frame ranges `A..B`, as the command line and the pipelines
//! write them: one parser for both.

use std::fmt;
use std::ops::Range;

/// One past the last frame number any range may reach: frame files are
/// numbered with five digits or six, and a sequence of a million frames is
/// far beyond what sppkit renders in one run.
pub const END_LIMIT: u32 = 1_000_000;

/// `A..B`, refused where it is empty (B must exceed A) or reaches past
/// [`END_LIMIT`].
pub fn parse(text: &str) -> Result<Range<u32>, String> {
    let (start, end) = text.split_once("..").ok_or_else(|| format!("`{text}` is not a range A..B"))?;
    let number = |part: &str| part.trim().parse::<u32>().map_err(|err| format!("`{part}` in `{text}`: {err}"));
    let range = number(start)?..number(end)?;
    if range.is_empty() {
        return Err(format!(
            "`{text}` is empty; the range is half-open, so 0..10 means frames 0 to 9 and B must exceed A"
        ));
    }
    bounded(range)
}

/// `range`, where it ends at [`END_LIMIT`] or before.
pub fn bounded(range: Range<u32>) -> Result<Range<u32>, String> {
    if range.end > END_LIMIT {
        return Err(format!(
            "frames {}..{} reach past frame {}, the most sppkit numbers",
            range.start,
            range.end,
            END_LIMIT - 1
        ));
    }
    Ok(range)
}

/// A frame range read from a pipeline's `"A..B"` string.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameRange(pub Range<u32>);

impl<'de> serde::Deserialize<'de> for FrameRange {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        parse(&text).map(FrameRange).map_err(serde::de::Error::custom)
    }
}

impl serde::Serialize for FrameRange {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.to_string())
    }
}

/// As [`parse`] reads it.
impl fmt::Display for FrameRange {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "{}..{}", self.0.start, self.0.end)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_are_half_open_and_read_back_as_written() {
        assert_eq!(parse("0..200").unwrap(), 0..200);
        assert_eq!(parse(" 3 .. 4 ").unwrap(), 3..4);
        assert_eq!(FrameRange(5..9).to_string(), "5..9");
        assert_eq!(parse(&FrameRange(5..9).to_string()).unwrap(), 5..9);
        assert_eq!(parse("0..1000000").unwrap(), 0..1_000_000);
        for (bad, says) in [
            ("5..2", "half-open"),
            ("3..3", "half-open"),
            ("zero..2", "`zero`"),
            ("7", "not a range"),
            ("0..4294967295", "reach past frame 999999"),
        ] {
            let message = parse(bad).unwrap_err();
            assert!(message.contains(says), "{bad}: {message}");
        }
        let read: Result<FrameRange, _> =
            toml::from_str::<toml::Value>("frames = \"4..1\"").unwrap().get("frames").unwrap().clone().try_into();
        assert!(read.unwrap_err().to_string().contains("half-open"));
    }
}
