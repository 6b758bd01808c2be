//! Headings, poses and single moves on the cell grid.
//!
//! Owns the movement rule shared by every search in the crate: one move goes one cell in one of
//! the four compass directions and the robot's new heading is the direction it moved in. The
//! **no-reversal rule** holds everywhere (DESIGN.md section 2): a move opposite to the current
//! heading is never allowed. Knows nothing of plots or of the GP.

use serde::{Deserialize, Serialize};

/// A grid square, `(row, col)`, row 0 at the top (north).
pub type Cell = (usize, usize);

/// Compass heading of the robot (north = up = decreasing row).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Heading {
    /// North: up, towards row 0.
    N,
    /// East: right, towards higher columns.
    E,
    /// South: down, towards higher rows.
    S,
    /// West: left, towards column 0.
    W,
}

impl Heading {
    /// All headings in the canonical search order (N, E, S, W): every deterministic tie-break
    /// between paths compares moves in this order.
    pub const ALL: [Heading; 4] = [Heading::N, Heading::E, Heading::S, Heading::W];

    /// Index 0..4 in [`Heading::ALL`] order.
    pub fn index(self) -> usize {
        match self {
            Heading::N => 0,
            Heading::E => 1,
            Heading::S => 2,
            Heading::W => 3,
        }
    }

    /// Inverse of [`Heading::index`]; `i` is taken modulo 4.
    pub fn from_index(i: usize) -> Heading {
        Heading::ALL[i % 4]
    }

    /// The reverse heading; a move in this direction is forbidden.
    pub fn opposite(self) -> Heading {
        Heading::from_index(self.index() + 2)
    }

    /// Row and column offset of one move in this direction.
    pub fn delta(self) -> (isize, isize) {
        match self {
            Heading::N => (-1, 0),
            Heading::E => (0, 1),
            Heading::S => (1, 0),
            Heading::W => (0, -1),
        }
    }

    /// True for N and S.
    pub fn is_vertical(self) -> bool {
        matches!(self, Heading::N | Heading::S)
    }

    /// The headings the robot may move in next when it currently faces `self`: every heading
    /// except the opposite one (forward, left, right).
    pub fn allowed_moves(self) -> impl Iterator<Item = Heading> {
        let back = self.opposite();
        Heading::ALL.into_iter().filter(move |h| *h != back)
    }
}

/// Where the robot is and which way it faces. JSON: `{"cell":[r,c],"heading":"S"}`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Pose {
    /// The cell the robot stands on, `[row, col]`.
    pub cell: Cell,
    /// The way the robot faces (the direction of its last move); it may not move opposite to it.
    pub heading: Heading,
}

impl Pose {
    /// The robot on `cell` facing `heading`.
    pub fn new(cell: Cell, heading: Heading) -> Self {
        Pose { cell, heading }
    }
}

/// The cell one move from `cell` in direction `h`, if it lies inside an `height` x `width` grid.
pub fn step(cell: Cell, h: Heading, height: usize, width: usize) -> Option<Cell> {
    let (dr, dc) = h.delta();
    let r = cell.0.checked_add_signed(dr)?;
    let c = cell.1.checked_add_signed(dc)?;
    (r < height && c < width).then_some((r, c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opposite_and_allowed_moves_exclude_reversal() {
        for h in Heading::ALL {
            assert_eq!(h.opposite().opposite(), h);
            assert_ne!(h.opposite(), h);
            let moves: Vec<Heading> = h.allowed_moves().collect();
            assert_eq!(moves.len(), 3);
            assert!(!moves.contains(&h.opposite()));
            assert!(moves.contains(&h));
        }
    }

    #[test]
    fn step_stays_inside_the_grid() {
        assert_eq!(step((0, 0), Heading::N, 3, 3), None);
        assert_eq!(step((0, 0), Heading::W, 3, 3), None);
        assert_eq!(step((0, 0), Heading::S, 3, 3), Some((1, 0)));
        assert_eq!(step((2, 2), Heading::E, 3, 3), None);
        assert_eq!(step((1, 1), Heading::E, 3, 3), Some((1, 2)));
    }

    #[test]
    fn pose_json_shape() {
        let p = Pose::new((3, 4), Heading::S);
        let s = serde_json::to_string(&p).unwrap();
        assert_eq!(s, r#"{"cell":[3,4],"heading":"S"}"#);
        let back: Pose = serde_json::from_str(&s).unwrap();
        assert_eq!(back, p);
    }
}
