//! A rectangular walled field as a map message, for rendering and extraction without a
//! server (benchmarks, tests, `--camera` experiments): `locus-field`'s walled layout
//! (the `middle-size-2001` preset's) at any size.

use crate::proto;
use locus_field::presets;
use locus_proto::convert::map_to_proto;

/// White walls 0.5 m high around `x_max` × `y_max` (half sizes); with `goal_half`, a
/// goal mouth of that half width in each end wall (see `presets::walled`).
pub fn walled_field(x_max: f64, y_max: f64, goal_half: Option<f64>) -> proto::FieldMap {
    map_to_proto(&presets::walled(x_max, y_max, goal_half))
}
