//! The pixel rectangle that the renderer draws and reads back and the tracker measures in: the
//! one plain type the two GPU stages share, so neither imports the other.

/// A pixel rectangle of the frame: columns x..x+w, rows y..y+h.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Rect {
    /// First column.
    pub x: u32,
    /// First row.
    pub y: u32,
    /// Width, px.
    pub w: u32,
    /// Height, px.
    pub h: u32,
}

impl Rect {
    /// The pixels in both, if any.
    pub fn intersect(&self, o: &Rect) -> Option<Rect> {
        let (x0, y0) = (self.x.max(o.x), self.y.max(o.y));
        let (x1, y1) = ((self.x + self.w).min(o.x + o.w), (self.y + self.h).min(o.y + o.h));
        (x1 > x0 && y1 > y0).then(|| Rect { x: x0, y: y0, w: x1 - x0, h: y1 - y0 })
    }

    /// The smallest rectangle holding both.
    pub fn union(&self, o: &Rect) -> Rect {
        let (x0, y0) = (self.x.min(o.x), self.y.min(o.y));
        let (x1, y1) = ((self.x + self.w).max(o.x + o.w), (self.y + self.h).max(o.y + o.h));
        Rect { x: x0, y: y0, w: x1 - x0, h: y1 - y0 }
    }

    /// This rectangle with `m` more pixels on each side, cut to a `w`×`h` frame.
    pub fn grown_within(&self, m: u32, w: u32, h: u32) -> Rect {
        let (x0, y0) = (self.x.saturating_sub(m), self.y.saturating_sub(m));
        let (x1, y1) = ((self.x + self.w + m).min(w), (self.y + self.h + m).min(h));
        Rect { x: x0, y: y0, w: x1.saturating_sub(x0), h: y1.saturating_sub(y0) }
    }

    /// Whether every pixel of `o` is in this one.
    pub fn contains(&self, o: &Rect) -> bool {
        o.x >= self.x && o.y >= self.y && o.x + o.w <= self.x + self.w && o.y + o.h <= self.y + self.h
    }

    /// This rectangle's pixels of `img` (cut to the image, as `image::imageops::crop_imm`),
    /// copied row by row.
    pub fn crop(&self, img: &image::RgbaImage) -> image::RgbaImage {
        let (iw, ih) = img.dimensions();
        let (x, y) = (self.x.min(iw), self.y.min(ih));
        let (w, h) = (self.w.min(iw - x), self.h.min(ih - y));
        let (stride, row) = (iw as usize * 4, w as usize * 4);
        let mut out = Vec::with_capacity(row * h as usize);
        for r in y as usize..(y + h) as usize {
            let start = r * stride + x as usize * 4;
            out.extend_from_slice(&img.as_raw()[start..start + row]);
        }
        image::RgbaImage::from_raw(w, h, out).unwrap_or_else(|| image::RgbaImage::new(0, 0))
    }
}

#[cfg(test)]
mod tests {
    /// `crop` is `image`'s crop, byte for byte: inside, at the edges, past them, empty.
    #[test]
    fn crop_is_images_crop() {
        let mut img = image::RgbaImage::new(37, 23);
        for (i, p) in img.pixels_mut().enumerate() {
            *p = image::Rgba([(i * 7) as u8, (i * 13) as u8, (i / 3) as u8, 255]);
        }
        for (x, y, w, h) in
            [(0, 0, 37, 23), (5, 3, 10, 11), (30, 20, 20, 20), (36, 22, 1, 1), (40, 30, 5, 5), (2, 2, 0, 4)]
        {
            let ours = super::Rect { x, y, w, h }.crop(&img);
            let theirs = image::imageops::crop_imm(&img, x, y, w, h).to_image();
            assert_eq!(ours, theirs, "({x}, {y}) {w}×{h}");
        }
    }

    use super::Rect;

    #[test]
    fn intersect_union_contains() {
        let a = Rect { x: 10, y: 10, w: 20, h: 10 };
        let b = Rect { x: 25, y: 5, w: 10, h: 10 };
        assert_eq!(a.intersect(&b), Some(Rect { x: 25, y: 10, w: 5, h: 5 }));
        assert_eq!(a.union(&b), Rect { x: 10, y: 5, w: 25, h: 15 });
        assert_eq!(a.intersect(&Rect { x: 30, y: 10, w: 5, h: 5 }), None);
        assert!(a.contains(&Rect { x: 12, y: 12, w: 3, h: 3 }) && !a.contains(&b));
        assert_eq!(a.grown_within(4, 100, 100), Rect { x: 6, y: 6, w: 28, h: 18 });
        assert_eq!(a.grown_within(15, 40, 22), Rect { x: 0, y: 0, w: 40, h: 22 });
    }
}
