//! Road reference lines: the five planView geometry kinds of OpenDRIVE.
//!
//! Each geometry maps a distance `ds` from its own start to a pose (x, y, heading) in the
//! map frame. Lines and arcs are closed-form; spirals (clothoids) integrate their heading
//! with Gauss-Legendre quadrature; poly3 and paramPoly3 are reparameterised by true arc
//! length through a table, so that `s` is a distance along the curve as it is for the
//! other kinds (this is also how CARLA reads them).

/// A point on a curve with the curve's tangent direction (radians, CCW from +x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
}

/// The shape of one planView record.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Line,
    Arc {
        curvature: f64,
    },
    Spiral {
        curv_start: f64,
        curv_end: f64,
    },
    /// v(u) = a + b u + c u^2 + d u^3 in the local frame.
    Poly3 {
        a: f64,
        b: f64,
        c: f64,
        d: f64,
        table: ArcTable,
    },
    /// u(p), v(p) cubic in p; `normalized` p runs over [0, 1], otherwise over [0, length].
    ParamPoly3 {
        u: [f64; 4],
        v: [f64; 4],
        normalized: bool,
        table: ArcTable,
    },
}

/// One planView record: a shape placed at (x, y, hdg) covering [s, s + length).
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    pub s: f64,
    pub x: f64,
    pub y: f64,
    pub hdg: f64,
    pub length: f64,
    pub shape: Shape,
}

// 5-point Gauss-Legendre nodes and weights on [-1, 1].
const GL_NODES: [f64; 5] = [
    0.0,
    -0.538_469_310_105_683,
    0.538_469_310_105_683,
    -0.906_179_845_938_664,
    0.906_179_845_938_664,
];
const GL_WEIGHTS: [f64; 5] = [
    0.568_888_888_888_889,
    0.478_628_670_499_366,
    0.478_628_670_499_366,
    0.236_926_885_056_189,
    0.236_926_885_056_189,
];

/// Integral of f over [a, b] with composite 5-point Gauss-Legendre on `panels` panels.
fn integrate(a: f64, b: f64, panels: usize, mut f: impl FnMut(f64) -> (f64, f64)) -> (f64, f64) {
    let h = (b - a) / panels as f64;
    let (mut sx, mut sy) = (0.0, 0.0);
    for p in 0..panels {
        let mid = a + (p as f64 + 0.5) * h;
        for (node, w) in GL_NODES.iter().zip(GL_WEIGHTS) {
            let (fx, fy) = f(mid + 0.5 * h * node);
            sx += w * fx;
            sy += w * fy;
        }
    }
    (sx * 0.5 * h, sy * 0.5 * h)
}

fn cubic(c: &[f64; 4], p: f64) -> f64 {
    c[0] + p * (c[1] + p * (c[2] + p * c[3]))
}

fn cubic_slope(c: &[f64; 4], p: f64) -> f64 {
    c[1] + p * (2.0 * c[2] + 3.0 * p * c[3])
}

/// Arc length as a function of a curve parameter, tabulated so that s -> parameter is a
/// binary search plus one Newton step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ArcTable {
    params: Vec<f64>,
    lengths: Vec<f64>,
}

impl ArcTable {
    /// Tabulates the arc length of a curve whose speed |dr/dp| is `speed(p)`, from p = 0 in
    /// steps of `dp`, up to `p_end` (when known) or until the length reaches `length`.
    fn build(speed: impl Fn(f64) -> f64, dp: f64, p_end: Option<f64>, length: f64) -> Self {
        let mut params = vec![0.0];
        let mut lengths = vec![0.0];
        let max_steps = 1_000_000;
        let mut p = 0.0;
        for _ in 0..max_steps {
            let next = match p_end {
                Some(end) => (p + dp).min(end),
                None => p + dp,
            };
            let (l, _) = integrate(p, next, 1, |q| (speed(q), 0.0));
            params.push(next);
            lengths.push(lengths.last().unwrap() + l);
            p = next;
            let done = match p_end {
                Some(end) => p >= end,
                None => *lengths.last().unwrap() >= length,
            };
            if done {
                break;
            }
        }
        ArcTable { params, lengths }
    }

    /// The parameter at arc length `s` (clamped to the table).
    fn param_at(&self, s: f64, speed: impl Fn(f64) -> f64) -> f64 {
        let n = self.lengths.len();
        if n < 2 {
            return 0.0;
        }
        let i = match self.lengths.binary_search_by(|l| l.total_cmp(&s)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.clamp(1, n - 1) - 1,
        };
        let (l0, l1) = (self.lengths[i], self.lengths[i + 1]);
        let (p0, p1) = (self.params[i], self.params[i + 1]);
        let f = if l1 > l0 { (s - l0) / (l1 - l0) } else { 0.0 };
        let mut p = p0 + f.clamp(0.0, 1.0) * (p1 - p0);
        // One Newton step on L(p) = s, L(p) integrated from the table's knot.
        let (l, _) = integrate(p0, p, 1, |q| (speed(q), 0.0));
        let v = speed(p);
        if v > 1e-12 {
            p += (s - (l0 + l)) / v;
        }
        p
    }
}

impl Geometry {
    /// A line, arc or spiral (the shapes that need no table).
    pub fn simple(s: f64, x: f64, y: f64, hdg: f64, length: f64, shape: Shape) -> Self {
        Geometry {
            s,
            x,
            y,
            hdg,
            length,
            shape,
        }
    }

    pub fn poly3(s: f64, x: f64, y: f64, hdg: f64, length: f64, coef: [f64; 4]) -> Self {
        let speed = move |u: f64| (1.0 + cubic_slope(&coef, u).powi(2)).sqrt();
        let table = ArcTable::build(speed, 0.05, None, length);
        Geometry {
            s,
            x,
            y,
            hdg,
            length,
            shape: Shape::Poly3 {
                a: coef[0],
                b: coef[1],
                c: coef[2],
                d: coef[3],
                table,
            },
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub fn param_poly3(
        s: f64,
        x: f64,
        y: f64,
        hdg: f64,
        length: f64,
        u: [f64; 4],
        v: [f64; 4],
        normalized: bool,
    ) -> Self {
        let speed = move |p: f64| cubic_slope(&u, p).hypot(cubic_slope(&v, p));
        let p_end = if normalized { 1.0 } else { length };
        let steps = (length / 0.05).ceil().max(8.0);
        let table = ArcTable::build(speed, p_end / steps, Some(p_end), length);
        Geometry {
            s,
            x,
            y,
            hdg,
            length,
            shape: Shape::ParamPoly3 {
                u,
                v,
                normalized,
                table,
            },
        }
    }

    /// Pose in the local frame (start at origin, heading 0) at distance `ds` from the start.
    fn local(&self, ds: f64) -> (f64, f64, f64) {
        match &self.shape {
            Shape::Line => (ds, 0.0, 0.0),
            Shape::Arc { curvature } => {
                let k = *curvature;
                if k.abs() < 1e-12 {
                    (ds, 0.0, 0.0)
                } else {
                    let th = k * ds;
                    (th.sin() / k, (1.0 - th.cos()) / k, th)
                }
            }
            Shape::Spiral {
                curv_start,
                curv_end,
            } => {
                let k0 = *curv_start;
                let c = if self.length > 0.0 {
                    (curv_end - curv_start) / self.length
                } else {
                    0.0
                };
                let heading = |t: f64| k0 * t + 0.5 * c * t * t;
                let panels = (ds.abs() / 2.0).ceil().max(1.0) as usize;
                let (x, y) = integrate(0.0, ds, panels, |t| {
                    let h = heading(t);
                    (h.cos(), h.sin())
                });
                (x, y, heading(ds))
            }
            Shape::Poly3 { a, b, c, d, table } => {
                let coef = [*a, *b, *c, *d];
                let speed = |u: f64| (1.0 + cubic_slope(&coef, u).powi(2)).sqrt();
                let u = table.param_at(ds, speed);
                (u, cubic(&coef, u), cubic_slope(&coef, u).atan())
            }
            Shape::ParamPoly3 { u, v, table, .. } => {
                let speed = |p: f64| cubic_slope(u, p).hypot(cubic_slope(v, p));
                let p = table.param_at(ds, speed);
                let (du, dv) = (cubic_slope(u, p), cubic_slope(v, p));
                (cubic(u, p), cubic(v, p), dv.atan2(du))
            }
        }
    }

    /// Pose in the map frame at distance `ds` from the start of this geometry.
    pub fn pose_at(&self, ds: f64) -> Pose {
        let (u, v, h) = self.local(ds);
        let (sin, cos) = self.hdg.sin_cos();
        Pose {
            x: self.x + cos * u - sin * v,
            y: self.y + sin * u + cos * v,
            heading: self.hdg + h,
        }
    }

    /// Signed curvature at distance `ds` (positive turns left).
    pub fn curvature_at(&self, ds: f64) -> f64 {
        match &self.shape {
            Shape::Line => 0.0,
            Shape::Arc { curvature } => *curvature,
            Shape::Spiral {
                curv_start,
                curv_end,
            } => curv_start + (curv_end - curv_start) * ds / self.length.max(1e-12),
            _ => {
                // Numerical curvature from the heading: these shapes are rare and smooth.
                let h = 0.01;
                let a = self.pose_at((ds - h).max(0.0)).heading;
                let b = self.pose_at((ds + h).min(self.length)).heading;
                let span = (ds + h).min(self.length) - (ds - h).max(0.0);
                if span > 0.0 {
                    wrap_angle(b - a) / span
                } else {
                    0.0
                }
            }
        }
    }
}

/// Angle wrapped to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    // Most angles are in range already: no `%`, which is a call to fmod.
    if -std::f64::consts::PI < a && a <= std::f64::consts::PI {
        return a;
    }
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_wrap_into_minus_pi_exclusive_to_pi() {
        use std::f64::consts::PI;
        assert_eq!(wrap_angle(0.5), 0.5);
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(1.5 * PI) + 0.5 * PI).abs() < 1e-12);
        assert!((wrap_angle(-7.0) - (2.0 * PI - 7.0)).abs() < 1e-12);
        assert!((wrap_angle(13.0) - (13.0 - 4.0 * PI)).abs() < 1e-12);
    }
    use std::f64::consts::PI;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() < tol, "{a} vs {b}");
    }

    #[test]
    fn line_moves_along_heading() {
        let g = Geometry::simple(0.0, 1.0, 2.0, PI / 2.0, 10.0, Shape::Line);
        let p = g.pose_at(3.0);
        close(p.x, 1.0, 1e-12);
        close(p.y, 5.0, 1e-12);
    }

    #[test]
    fn quarter_arc_ends_at_radius() {
        // Radius 10, quarter circle to the left from the origin heading +x: ends at (10, 10).
        let g = Geometry::simple(
            0.0,
            0.0,
            0.0,
            0.0,
            10.0 * PI / 2.0,
            Shape::Arc { curvature: 0.1 },
        );
        let p = g.pose_at(g.length);
        close(p.x, 10.0, 1e-9);
        close(p.y, 10.0, 1e-9);
        close(p.heading, PI / 2.0, 1e-12);
    }

    #[test]
    fn spiral_with_constant_curvature_is_an_arc() {
        let arc = Geometry::simple(0.0, 3.0, -1.0, 0.3, 20.0, Shape::Arc { curvature: 0.05 });
        let spi = Geometry::simple(
            0.0,
            3.0,
            -1.0,
            0.3,
            20.0,
            Shape::Spiral {
                curv_start: 0.05,
                curv_end: 0.05,
            },
        );
        for ds in [0.0, 5.0, 13.3, 20.0] {
            let (a, b) = (arc.pose_at(ds), spi.pose_at(ds));
            close(a.x, b.x, 1e-9);
            close(a.y, b.y, 1e-9);
            close(a.heading, b.heading, 1e-12);
        }
    }

    #[test]
    fn clothoid_matches_fresnel_series() {
        // Clothoid from curvature 0 to 1/A^2 * L: x = int cos(t^2 / (2 A^2)), the Fresnel
        // integral. With c = 0.02 per m, L = 10: x = sum_n (-1)^n c^{2n} L^{4n+1} / ((2n)! 4^n (4n+1)).
        let (c, l) = (0.02_f64, 10.0_f64);
        let g = Geometry::simple(
            0.0,
            0.0,
            0.0,
            0.0,
            l,
            Shape::Spiral {
                curv_start: 0.0,
                curv_end: c * l,
            },
        );
        let mut x = 0.0;
        let mut y = 0.0;
        let mut fact = 1.0; // k!
        for k in 0..20 {
            if k > 0 {
                fact *= k as f64;
            }
            // (c t^2 / 2)^k / k! integrated: c^k L^{2k+1} / (2^k k! (2k+1))
            let term = c.powi(k) * l.powi(2 * k + 1) / (2f64.powi(k) * fact * (2 * k + 1) as f64);
            match k % 4 {
                0 => x += term,
                1 => y += term,
                2 => x -= term,
                _ => y -= term,
            }
        }
        let p = g.pose_at(l);
        close(p.x, x, 1e-9);
        close(p.y, y, 1e-9);
        close(p.heading, 0.5 * c * l * l, 1e-12);
    }

    #[test]
    fn poly3_is_parameterised_by_arc_length() {
        // v = 0.01 u^2: the point at arc length s satisfies int_0^u sqrt(1 + (0.02 t)^2) = s.
        let g = Geometry::poly3(0.0, 0.0, 0.0, 0.0, 30.0, [0.0, 0.0, 0.01, 0.0]);
        let p = g.pose_at(20.0);
        // Arc length of the parabola y = a x^2 up to x = u, a = 0.01.
        let len = |u: f64| {
            let a = 0.01;
            let q = 2.0 * a * u;
            (q * (1.0 + q * q).sqrt() + (q + (1.0 + q * q).sqrt()).ln()) / (4.0 * a)
        };
        close(len(p.x), 20.0, 1e-7);
        close(p.y, 0.01 * p.x * p.x, 1e-9);
        close(p.heading, (0.02 * p.x).atan(), 1e-9);
    }

    #[test]
    fn param_poly3_straight_line_matches_line() {
        // u = 2p, v = 0 with p in [0, 1] normalised: a 2 m straight piece.
        let g = Geometry::param_poly3(0.0, 5.0, 5.0, PI, 2.0, [0.0, 2.0, 0.0, 0.0], [0.0; 4], true);
        let p = g.pose_at(1.5);
        close(p.x, 3.5, 1e-9);
        close(p.y, 5.0, 1e-9);
        close(wrap_angle(p.heading - PI), 0.0, 1e-12);
    }

    #[test]
    fn param_poly3_arclength_range_follows_the_curve() {
        // A cubic Bezier-like S curve with p in metres: arc length from the table equals the
        // integral computed independently with many trapezoids.
        let u = [0.0, 1.0, 0.0, 0.0];
        let v = [0.0, 0.0, 0.02, -0.0004];
        let g = Geometry::param_poly3(0.0, 0.0, 0.0, 0.0, 30.0, u, v, false);
        let p_target = 12.0;
        let mut len = 0.0;
        let n = 200_000;
        for i in 0..n {
            let a = p_target * i as f64 / n as f64;
            let b = p_target * (i + 1) as f64 / n as f64;
            let sp = |p: f64| cubic_slope(&u, p).hypot(cubic_slope(&v, p));
            len += 0.5 * (sp(a) + sp(b)) * (b - a);
        }
        let pose = g.pose_at(len);
        close(pose.x, cubic(&u, p_target), 1e-6);
        close(pose.y, cubic(&v, p_target), 1e-6);
    }

    #[test]
    fn wrap_angle_range() {
        close(wrap_angle(3.0 * PI), PI, 1e-12);
        close(wrap_angle(-PI / 2.0 - 2.0 * PI), -PI / 2.0, 1e-12);
    }
}
