//! Border-line vision of a robot with one frontal camera on a walled field (Marando,
//! Piaggio & Scalzo): the camera model and its floor table, classified images, a
//! renderer of the walled field, and the extractor of border-line segments.

pub mod camera;
pub mod drive;
pub mod extract;
pub mod field;
pub mod image;
pub mod percepts;
pub mod render;
pub mod run;

pub use camera::Camera;
pub use extract::{ExtractParams, Extraction, Extractor, Rejection, Segment};
pub use field::walled_field;
pub use image::{Class, ClassImage};
pub use render::Scene;
