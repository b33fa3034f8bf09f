//! Scene frame, cameras and the embedded demo scene (being written).
