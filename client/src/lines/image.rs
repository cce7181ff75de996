//! A colour-classified camera image (what a robot's colour segmentation produces), and
//! reading/writing it as PNG or PPM through the `image` crate.

use std::path::Path;

/// The colour classes the border-line extraction distinguishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Class {
    /// Anything else: the room beyond the walls, robots, unclassified pixels.
    #[default]
    Other,
    /// The field's green carpet.
    Green,
    /// The white walls.
    White,
    /// Goal colours.
    Blue,
    Yellow,
    /// Writing (advertising) on the walls.
    Black,
}

impl Class {
    /// Every class, once.
    pub(crate) const ALL: [Class; 6] = [
        Class::Other,
        Class::Green,
        Class::White,
        Class::Blue,
        Class::Yellow,
        Class::Black,
    ];

    /// The colour a classified image is drawn in.
    pub fn rgb(self) -> [u8; 3] {
        match self {
            Class::Other => [128, 128, 128],
            Class::Green => [0, 150, 0],
            Class::White => [255, 255, 255],
            Class::Blue => [0, 0, 255],
            Class::Yellow => [255, 255, 0],
            Class::Black => [0, 0, 0],
        }
    }

    /// The class whose drawing colour is nearest to `rgb`.
    pub fn nearest(rgb: [u8; 3]) -> Class {
        let d = |c: Class| {
            c.rgb()
                .iter()
                .zip(rgb)
                .map(|(&a, b)| (a as i32 - b as i32).pow(2))
                .sum::<i32>()
        };
        Class::ALL
            .into_iter()
            .min_by_key(|&c| d(c))
            .unwrap_or_default()
    }
}

/// A classified image, `width` pixels along `u` (the world vertical for the turned
/// camera, top first) and `height` along `v` (left of the view first).
#[derive(Debug, Clone, PartialEq)]
pub struct ClassImage {
    pub width: usize,
    pub height: usize,
    /// Column-major: pixel (u, v) at `v * width + u`, so a scan along `u` is contiguous.
    pixels: Vec<Class>,
}

impl ClassImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            pixels: vec![Class::Other; width * height],
        }
    }

    pub fn get(&self, u: usize, v: usize) -> Class {
        self.pixels[v * self.width + u]
    }

    pub fn set(&mut self, u: usize, v: usize, c: Class) {
        self.pixels[v * self.width + u] = c;
    }

    /// The pixels of scan line `v`, from the top of the view down.
    pub fn scan_line(&self, v: usize) -> &[Class] {
        &self.pixels[v * self.width..(v + 1) * self.width]
    }

    /// Writes the image as a picture file (PNG or PPM by the extension), drawn as the
    /// camera sees it: `u` down the picture, `v` across.
    pub fn save(&self, path: &Path) -> Result<(), image::ImageError> {
        let mut img = image::RgbImage::new(self.height as u32, self.width as u32);
        for v in 0..self.height {
            for u in 0..self.width {
                img.put_pixel(v as u32, u as u32, image::Rgb(self.get(u, v).rgb()));
            }
        }
        img.save(path)
    }

    /// Reads a picture file (PNG, PPM, …) drawn as `save` draws: each pixel becomes
    /// the class of the nearest class colour.
    pub fn load(path: &Path) -> Result<Self, image::ImageError> {
        let img = image::open(path)?.to_rgb8();
        let (cols, rows) = img.dimensions();
        let mut out = ClassImage::new(rows as usize, cols as usize);
        for (x, y, p) in img.enumerate_pixels() {
            out.set(y as usize, x as usize, Class::nearest(p.0));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_survive_png_and_ppm() {
        let mut img = ClassImage::new(8, 6);
        img.set(3, 2, Class::Green);
        img.set(7, 5, Class::Yellow);
        img.set(0, 0, Class::Black);
        let dir = std::env::temp_dir();
        for ext in ["png", "ppm"] {
            let path = dir.join(format!("locus-class-image-{}.{ext}", std::process::id()));
            img.save(&path).unwrap();
            let back = ClassImage::load(&path).unwrap();
            std::fs::remove_file(&path).ok();
            assert_eq!(back, img, "{ext}");
        }
        assert_eq!(Class::nearest([10, 140, 20]), Class::Green);
    }
}
