//! Oriented boxes and their overlap (separating axis test).

/// A car's footprint: centre, heading, half length and half width.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OBox {
    pub cx: f64,
    pub cy: f64,
    pub yaw: f64,
    pub half_len: f64,
    pub half_wid: f64,
}

impl OBox {
    /// The four corners, counter-clockwise from front left.
    pub fn corners(&self) -> [(f64, f64); 4] {
        let (s, c) = self.yaw.sin_cos();
        let (fx, fy) = (c * self.half_len, s * self.half_len);
        let (lx, ly) = (-s * self.half_wid, c * self.half_wid);
        [
            (self.cx + fx + lx, self.cy + fy + ly),
            (self.cx - fx + lx, self.cy - fy + ly),
            (self.cx - fx - lx, self.cy - fy - ly),
            (self.cx + fx - lx, self.cy + fy - ly),
        ]
    }

    /// Radius of the circle around the box.
    pub fn radius(&self) -> f64 {
        // Not `hypot`: libm's is several times slower, and no overflow threatens a car.
        (self.half_len * self.half_len + self.half_wid * self.half_wid).sqrt()
    }
}

/// Whether two oriented boxes overlap.
pub fn overlap(a: &OBox, b: &OBox) -> bool {
    let (dx, dy) = (b.cx - a.cx, b.cy - a.cy);
    let r = a.radius() + b.radius();
    if dx * dx + dy * dy > r * r {
        return false;
    }
    // Each box's heading and its normal are the axes that can separate them.
    let (sa, ca) = a.yaw.sin_cos();
    let (sb, cb) = b.yaw.sin_cos();
    // Half extent along the axis (c, s) of a box with heading (oc, os).
    let project = |o: &OBox, (os, oc): (f64, f64), (s, c): (f64, f64)| {
        o.half_len * (oc * c + os * s).abs() + o.half_wid * (-os * c + oc * s).abs()
    };
    [(sa, ca), (ca, -sa), (sb, cb), (cb, -sb)]
        .into_iter()
        .all(|(s, c)| {
            let dist = (dx * c + dy * s).abs();
            dist <= project(a, (sa, ca), (s, c)) + project(b, (sb, cb), (s, c))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car(cx: f64, cy: f64, yaw: f64) -> OBox {
        OBox {
            cx,
            cy,
            yaw,
            half_len: 2.3,
            half_wid: 1.0,
        }
    }

    #[test]
    fn side_by_side_and_nose_to_tail() {
        assert!(!overlap(&car(0.0, 0.0, 0.0), &car(0.0, 2.1, 0.0)));
        assert!(overlap(&car(0.0, 0.0, 0.0), &car(0.0, 1.9, 0.0)));
        assert!(!overlap(&car(0.0, 0.0, 0.0), &car(4.7, 0.0, 0.0)));
        assert!(overlap(&car(0.0, 0.0, 0.0), &car(4.5, 0.0, 0.0)));
    }

    #[test]
    fn rotated_boxes_need_the_other_axes() {
        // A box turned 45 degrees whose circle reaches but whose corner does not.
        let a = car(0.0, 0.0, 0.0);
        let b = OBox {
            cx: 0.0,
            cy: 2.9,
            yaw: std::f64::consts::FRAC_PI_4,
            half_len: 1.0,
            half_wid: 1.0,
        };
        // b's lowest corner is at 2.9 - sqrt(2) = 1.486 > 1.0: apart.
        assert!(!overlap(&a, &b));
        let b = OBox { cy: 2.3, ..b };
        // Now at 0.886 < 1.0: touching a's top side.
        assert!(overlap(&a, &b));
    }

    #[test]
    fn corners_of_a_unit_box() {
        let b = OBox {
            cx: 1.0,
            cy: 1.0,
            yaw: 0.0,
            half_len: 2.0,
            half_wid: 1.0,
        };
        assert_eq!(
            b.corners(),
            [(3.0, 2.0), (-1.0, 2.0), (-1.0, 0.0), (3.0, 0.0)]
        );
    }
}
