//! The dataset splits a run may name and the code each travels as in
//! [`shm_schema::EpisodeRef::split`]. The names are simcore's [`Split`]; a split's code is its
//! index in [`Split::ALL`], so the learner and every actor agree without a table of their own.

use simcore::procgen::Split;

/// The split names, in code order.
pub fn split_names() -> [&'static str; 4] {
    Split::ALL.map(Split::name)
}

/// The wire code of a split name.
pub fn split_code(name: &str) -> Option<u32> {
    Split::ALL
        .iter()
        .position(|s| s.name() == name)
        .map(|i| i as u32)
}

/// The split name of a wire code.
pub fn split_name(code: u32) -> Option<&'static str> {
    Split::ALL.get(code as usize).map(|s| s.name())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_and_names_round_trip() {
        for (i, name) in split_names().iter().enumerate() {
            assert_eq!(split_code(name), Some(i as u32));
            assert_eq!(split_name(i as u32), Some(*name));
        }
        assert_eq!(split_code("val"), None);
        assert_eq!(split_name(4), None);
        assert_eq!(split_names(), ["train", "val_seen", "val_unseen", "test"]);
    }
}
