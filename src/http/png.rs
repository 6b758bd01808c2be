//! SVG to PNG for `map.png`: the map's SVG rasterised by resvg, with an embedded font.
//!
//! Owns the rasteriser's set-up (one font database holding DejaVu Sans, compiled into the binary
//! and used for every sans-serif text, no system fonts, so a PNG looks the same on every machine)
//! and the bounds on the image it makes; the picture itself is [`super::map`]'s SVG.

use std::sync::{Arc, OnceLock};

use resvg::tiny_skia;
use resvg::usvg::{self, fontdb};

/// DejaVu Sans 2.37 (Bitstream Vera licence: `fonts/LICENSE`).
const FONT: &[u8] = include_bytes!("fonts/DejaVuSans.ttf");

/// Device pixels per SVG pixel (crisp on high-density screens and in reports).
pub const PNG_ZOOM: f32 = 2.0;
/// Longest side of a PNG, in pixels: larger pictures are drawn at a smaller zoom.
pub const MAX_PNG_SIDE: u32 = 4096;

/// Why an SVG could not be rasterised.
#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    /// The SVG did not parse (a bug in the map's renderer: the message says where).
    #[error("the map's SVG does not parse: {0}")]
    Parse(String),
    /// The image would need more memory than the request may use.
    #[error("a {width} x {height} PNG needs {bytes} bytes of pixels, above the limit of {max}")]
    TooLarge {
        /// Pixels across.
        width: u32,
        /// Pixels down.
        height: u32,
        /// Bytes of the pixel buffer.
        bytes: u64,
        /// The request's memory limit.
        max: u64,
    },
    /// The PNG encoder failed.
    #[error("PNG encoding failed: {0}")]
    Encode(String),
}

fn fonts() -> Arc<fontdb::Database> {
    static FONTS: OnceLock<Arc<fontdb::Database>> = OnceLock::new();
    FONTS
        .get_or_init(|| {
            let mut db = fontdb::Database::new();
            db.load_font_data(FONT.to_vec());
            db.set_sans_serif_family("DejaVu Sans");
            Arc::new(db)
        })
        .clone()
}

/// The size of the PNG of an SVG of `width` x `height` pixels: [`PNG_ZOOM`] times larger, at a
/// smaller zoom when that would exceed [`MAX_PNG_SIDE`]; never below one pixel.
pub fn png_size(width: f32, height: f32) -> (u32, u32, f32) {
    let longest = width.max(height).max(1.0);
    let zoom = PNG_ZOOM.min(MAX_PNG_SIDE as f32 / longest);
    let side = |v: f32| ((v * zoom).ceil() as u32).clamp(1, MAX_PNG_SIDE);
    (side(width), side(height), zoom)
}

/// The PNG of `svg` (white background), refusing images whose pixels would need more than
/// `max_bytes`.
pub fn svg_to_png(svg: &str, max_bytes: u64) -> Result<Vec<u8>, RasterError> {
    let options = usvg::Options {
        fontdb: fonts(),
        ..usvg::Options::default()
    };
    let tree =
        usvg::Tree::from_str(svg, &options).map_err(|e| RasterError::Parse(e.to_string()))?;
    let size = tree.size();
    let (width, height, zoom) = png_size(size.width(), size.height());
    let bytes = u64::from(width) * u64::from(height) * 4;
    if bytes > max_bytes {
        return Err(RasterError::TooLarge {
            width,
            height,
            bytes,
            max: max_bytes,
        });
    }
    let mut pixmap = tiny_skia::Pixmap::new(width, height).ok_or(RasterError::TooLarge {
        width,
        height,
        bytes,
        max: max_bytes,
    })?;
    pixmap.fill(tiny_skia::Color::WHITE);
    resvg::render(
        &tree,
        tiny_skia::Transform::from_scale(zoom, zoom),
        &mut pixmap.as_mut(),
    );
    pixmap
        .encode_png()
        .map_err(|e| RasterError::Encode(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pixel at (x, y) of a decoded PNG, as RGBA.
    fn pixel(png: &[u8], x: u32, y: u32) -> [u8; 4] {
        let image = tiny_skia::Pixmap::decode_png(png).expect("a PNG");
        let p = image.pixel(x, y).expect("inside").demultiply();
        [p.red(), p.green(), p.blue(), p.alpha()]
    }

    #[test]
    fn draws_shapes_and_text_at_twice_the_size() {
        let svg = r##"<svg xmlns="http://www.w3.org/2000/svg" width="100" height="40" font-family="sans-serif">
            <rect x="0" y="0" width="50" height="40" fill="#ff0000"/>
            <text x="55" y="30" font-size="30">Ag</text></svg>"##;
        let png = svg_to_png(svg, 1 << 30).expect("a PNG");
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
        let image = tiny_skia::Pixmap::decode_png(&png).unwrap();
        assert_eq!((image.width(), image.height()), (200, 80));
        assert_eq!(pixel(&png, 20, 20), [255, 0, 0, 255]);
        assert_eq!(
            pixel(&png, 195, 5),
            [255, 255, 255, 255],
            "white background"
        );
        // The embedded font drew the text: some dark pixels right of the rectangle.
        let dark = (110..200)
            .flat_map(|x| (0..80).map(move |y| (x, y)))
            .filter(|&(x, y)| image.pixel(x, y).is_some_and(|p| p.red() < 100))
            .count();
        assert!(dark > 100, "text pixels: {dark}");
    }

    #[test]
    fn large_pictures_are_zoomed_down_and_memory_is_bounded() {
        assert_eq!(png_size(760.0, 500.0), (1520, 1000, 2.0));
        let (w, h, zoom) = png_size(10_000.0, 100.0);
        assert_eq!((w, h), (MAX_PNG_SIDE, 41));
        assert!(zoom < 1.0);
        let svg = r#"<svg xmlns="http://www.w3.org/2000/svg" width="100" height="100"/>"#;
        match svg_to_png(svg, 1000) {
            Err(RasterError::TooLarge { bytes, .. }) => assert_eq!(bytes, 200 * 200 * 4),
            other => panic!("expected TooLarge, got {other:?}"),
        }
        assert!(matches!(
            svg_to_png("<svg", 1 << 20),
            Err(RasterError::Parse(_))
        ));
    }
}
