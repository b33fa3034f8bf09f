//! The Bevy integration (being written).
