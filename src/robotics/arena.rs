//! The arena rectangle in metres and its wall barrier functions.

use nalgebra::Vector2;

/// Rectangular arena (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arena {
    /// Lower x bound (m).
    pub x_min: f64,
    /// Upper x bound (m).
    pub x_max: f64,
    /// Lower y bound (m).
    pub y_min: f64,
    /// Upper y bound (m).
    pub y_max: f64,
}

impl Default for Arena {
    /// The paper's 2 m x 2 m arena with its corner at the origin.
    fn default() -> Self {
        Self {
            x_min: 0.0,
            x_max: 2.0,
            y_min: 0.0,
            y_max: 2.0,
        }
    }
}

impl Arena {
    /// The arena shrunk by `margin` on every side (may be empty).
    pub fn shrunk(&self, margin: f64) -> Self {
        Self {
            x_min: self.x_min + margin,
            x_max: self.x_max - margin,
            y_min: self.y_min + margin,
            y_max: self.y_max - margin,
        }
    }

    /// True if `p` lies in the closed rectangle.
    pub fn contains(&self, p: Vector2<f64>) -> bool {
        p.x >= self.x_min && p.x <= self.x_max && p.y >= self.y_min && p.y <= self.y_max
    }

    /// Barrier values `[x - x_min, x_max - x, y - y_min, y_max - y]` (m); all >= 0 inside.
    pub fn barriers(&self, p: Vector2<f64>) -> [f64; 4] {
        [
            p.x - self.x_min,
            self.x_max - p.x,
            p.y - self.y_min,
            self.y_max - p.y,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_two_by_two_metres() {
        let a = Arena::default();
        assert_eq!((a.x_max - a.x_min, a.y_max - a.y_min), (2.0, 2.0));
    }

    #[test]
    fn barriers_are_wall_distances() {
        let a = Arena::default().shrunk(0.1);
        let h = a.barriers(Vector2::new(0.5, 1.7));
        let want = [0.4, 1.4, 1.6, 0.2];
        for (g, w) in h.iter().zip(want) {
            assert!((g - w).abs() < 1e-12);
        }
        assert!(a.contains(Vector2::new(0.5, 1.7)));
        assert!(!a.contains(Vector2::new(0.05, 1.0)));
    }
}
