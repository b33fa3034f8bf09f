//! Collision meshes (being written).
