//! The shared ball: percept relations (a ball and a landmark in one image constrain the
//! ball without the robot's pose), the goal locus metric, the particle ball model with
//! its Kalman track, the belief-merge baseline, and the fusion policy that turns one
//! frame into relations and picks the method the field was created with.

pub mod batch_fix;
pub(crate) mod fix_window;
pub(crate) mod fusion;
pub(crate) mod laplace;
pub(crate) mod locus_metric;
pub(crate) mod merge;
pub mod model;
pub mod relations;
pub(crate) mod track;
