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
