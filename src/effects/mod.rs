//! Weather effect presets (being written).
