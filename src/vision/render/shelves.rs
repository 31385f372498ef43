//! Where a batch's window parts go in its atlas ([`super::WindowBatch`]): packed on shelves, so
//! that the read-back is one copy a shelf — on CPU drivers a copy costs more than the bytes it
//! moves — and only the parts' pixels travel, not a slot's worth each.

use crate::vision::rect::Rect;

/// Where the parts of one submission go in the atlas: left to right on shelves, a shelf as tall
/// as its tallest part, the next below it. Parts no larger than a slot always fit: a shelf of
/// the atlas's width holds at least a row of slots' worth, and is no taller than a slot.
pub(super) struct Shelves {
    width: u32,
    /// Finished shelves: top row, width used, height.
    done: Vec<(u32, u32, u32)>,
    /// The open shelf.
    open: (u32, u32, u32),
}

impl Shelves {
    pub(super) fn new(width: u32) -> Self {
        Shelves { width, done: Vec::new(), open: (0, 0, 0) }
    }

    /// The top-left atlas pixel of part `r`.
    pub(super) fn place(&mut self, r: Rect) -> (u32, u32) {
        let (y, used, h) = self.open;
        if used > 0 && used + r.w > self.width {
            self.done.push(self.open);
            self.open = (y + h, 0, 0);
        }
        let (y, used, h) = self.open;
        self.open = (y, used + r.w, h.max(r.h));
        (used, y)
    }

    /// Every shelf with a part: top row, width used, height.
    pub(super) fn all(&self) -> impl Iterator<Item = &(u32, u32, u32)> {
        self.done.iter().chain((self.open.1 > 0).then_some(&self.open))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use smc_control::rng::Rng;

    /// Parts no larger than a slot, as many as there are slots, never overlap and stay inside
    /// the atlas of `across` × `down` slots; every part lies on one of the shelves listed.
    #[test]
    fn parts_of_any_size_fit_the_atlas_without_overlapping() {
        let mut rng = Rng::new(3, 4);
        for case in 0..200 {
            let (sw, sh) = (10 + (rng.uniform() * 90.0) as u32, 10 + (rng.uniform() * 90.0) as u32);
            let (across, down) = (1 + (rng.uniform() * 12.0) as u32, 1 + (rng.uniform() * 5.0) as u32);
            let mut shelves = Shelves::new(across * sw);
            let mut placed: Vec<Rect> = Vec::new();
            for _ in 0..across * down {
                let (w, h) = (1 + (rng.uniform() * sw as f64) as u32 % sw, 1 + (rng.uniform() * sh as f64) as u32 % sh);
                let (x, y) = shelves.place(Rect { x: 0, y: 0, w, h });
                let r = Rect { x, y, w, h };
                assert!(x + w <= across * sw && y + h <= down * sh, "case {case}: {r:?} outside");
                assert!(placed.iter().all(|p| p.intersect(&r).is_none()), "case {case}: {r:?} overlaps");
                let on = shelves.all().filter(|&&(sy, used, height)| sy <= y && y + h <= sy + height && x + w <= used);
                assert_eq!(on.count(), 1, "case {case}: {r:?} not on one shelf");
                placed.push(r);
            }
        }
    }
}
