//! Fixed-capacity UTF-8 strings that live inside `#[repr(C)]` messages.

use iceoryx2::prelude::ZeroCopySend;

use crate::SchemaError;

/// A UTF-8 string of at most `N` bytes stored inline: a length, a reserved word and the bytes.
///
/// `N` should be a multiple of 8 so the type has no implicit padding. Bytes past `len` are zero.
#[derive(Clone, Copy, PartialEq, Eq, Hash, ZeroCopySend)]
#[repr(C)]
pub struct FixedStr<const N: usize> {
    len: u32,
    reserved: u32,
    bytes: [u8; N],
}

/// Scene or episode identifier, at most 64 bytes.
pub type SceneId = FixedStr<64>;
/// Free-text reason of an episode end, at most 128 bytes.
pub type Reason = FixedStr<128>;

impl<const N: usize> FixedStr<N> {
    /// Capacity in bytes.
    pub const CAPACITY: usize = N;

    /// The empty string.
    pub const EMPTY: Self = Self {
        len: 0,
        reserved: 0,
        bytes: [0; N],
    };

    /// Copies `s`, refusing strings longer than `N` bytes.
    pub fn new(s: &str) -> Result<Self, SchemaError> {
        if s.len() > N {
            return Err(SchemaError::StringTooLong {
                len: s.len(),
                capacity: N,
            });
        }
        let mut out = Self::EMPTY;
        out.bytes[..s.len()].copy_from_slice(s.as_bytes());
        out.len = s.len() as u32;
        Ok(out)
    }

    /// Copies `s`, cutting it at the last character boundary that fits (for free-text reasons).
    pub fn truncated(s: &str) -> Self {
        let mut end = s.len().min(N);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        match Self::new(&s[..end]) {
            Ok(v) => v,
            Err(_) => Self::EMPTY,
        }
    }

    /// The string, or [`SchemaError::CorruptString`] if the length or bytes are invalid.
    pub fn as_str(&self) -> Result<&str, SchemaError> {
        let len = self.len as usize;
        if len > N {
            return Err(SchemaError::CorruptString);
        }
        std::str::from_utf8(&self.bytes[..len]).map_err(|_| SchemaError::CorruptString)
    }

    /// Length in bytes as stored (not validated).
    pub fn len(&self) -> usize {
        self.len as usize
    }

    /// True if the string is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl<const N: usize> Default for FixedStr<N> {
    fn default() -> Self {
        Self::EMPTY
    }
}

impl<const N: usize> std::fmt::Debug for FixedStr<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.as_str() {
            Ok(s) => write!(f, "{s:?}"),
            Err(_) => write!(f, "<corrupt FixedStr<{N}> len={}>", self.len),
        }
    }
}

#[cfg(feature = "serde")]
impl<const N: usize> serde::Serialize for FixedStr<N> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str().map_err(serde::ser::Error::custom)?)
    }
}

#[cfg(feature = "serde")]
impl<'de, const N: usize> serde::Deserialize<'de> for FixedStr<N> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = <std::borrow::Cow<'de, str> as serde::Deserialize>::deserialize(d)?;
        Self::new(&s).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_limits() {
        let s = SceneId::new("scene_0042/ep_7").unwrap();
        assert_eq!(s.as_str().unwrap(), "scene_0042/ep_7");
        assert!(SceneId::new(&"x".repeat(65)).is_err());
        assert_eq!(SceneId::new(&"x".repeat(64)).unwrap().len(), 64);
        // 'é' is two bytes; cutting must not split it.
        let r = FixedStr::<8>::truncated("abcdefgé");
        assert_eq!(r.as_str().unwrap(), "abcdefg");
    }
}
