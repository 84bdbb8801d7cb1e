//! Roads as the loader keeps them: reference line, lane offset, lane sections, lanes, and
//! the two conversions at the heart of all road code, (s, t) -> (x, y) along a lane.

use super::geometry::{Geometry, Pose};

/// A cubic a + b ds + c ds^2 + d ds^3 valid from `s` (ds = query - s) to the next record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cubic {
    pub s: f64,
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub d: f64,
}

impl Cubic {
    pub fn value(&self, s: f64) -> f64 {
        let t = s - self.s;
        self.a + t * (self.b + t * (self.c + t * self.d))
    }
    pub fn slope(&self, s: f64) -> f64 {
        let t = s - self.s;
        self.b + t * (2.0 * self.c + 3.0 * t * self.d)
    }
}

/// The record in force at `s`: the last one starting at or before it (the first if none).
pub fn record_at<T>(records: &[T], s: f64, start: impl Fn(&T) -> f64) -> Option<&T> {
    if records.is_empty() {
        return None;
    }
    let i = records.partition_point(|r| start(r) <= s);
    Some(&records[i.saturating_sub(1)])
}

/// Value and slope of a piecewise cubic at `s` (zero where there are no records).
pub fn piecewise(records: &[Cubic], s: f64) -> (f64, f64) {
    record_at(records, s, |c| c.s).map_or((0.0, 0.0), |c| (c.value(s), c.slope(s)))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LaneType {
    Driving,
    Shoulder,
    Sidewalk,
    Border,
    Stop,
    Parking,
    Biking,
    Restricted,
    Median,
    None,
    Other,
}

impl LaneType {
    pub fn parse(s: &str) -> LaneType {
        match s.to_ascii_lowercase().as_str() {
            "driving" => LaneType::Driving,
            "shoulder" => LaneType::Shoulder,
            "sidewalk" | "walking" => LaneType::Sidewalk,
            "border" => LaneType::Border,
            "stop" => LaneType::Stop,
            "parking" => LaneType::Parking,
            "biking" => LaneType::Biking,
            "restricted" => LaneType::Restricted,
            "median" => LaneType::Median,
            "none" => LaneType::None,
            _ => LaneType::Other,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            LaneType::Driving => "driving",
            LaneType::Shoulder => "shoulder",
            LaneType::Sidewalk => "sidewalk",
            LaneType::Border => "border",
            LaneType::Stop => "stop",
            LaneType::Parking => "parking",
            LaneType::Biking => "biking",
            LaneType::Restricted => "restricted",
            LaneType::Median => "median",
            LaneType::None => "none",
            LaneType::Other => "other",
        }
    }
}

/// Road mark types, named as CARLA's `carla.LaneMarkingType` prints them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MarkType {
    None,
    Solid,
    Broken,
    SolidSolid,
    SolidBroken,
    BrokenSolid,
    BrokenBroken,
    BottsDots,
    Grass,
    Curb,
    Other,
}

impl MarkType {
    pub fn parse(s: &str) -> MarkType {
        match s.trim().to_ascii_lowercase().as_str() {
            "none" | "" => MarkType::None,
            "solid" => MarkType::Solid,
            "broken" => MarkType::Broken,
            "solid solid" => MarkType::SolidSolid,
            "solid broken" => MarkType::SolidBroken,
            "broken solid" => MarkType::BrokenSolid,
            "broken broken" => MarkType::BrokenBroken,
            "botts dots" => MarkType::BottsDots,
            "grass" => MarkType::Grass,
            "curb" => MarkType::Curb,
            _ => MarkType::Other,
        }
    }
    /// CARLA's name for it.
    pub fn carla_name(self) -> &'static str {
        match self {
            MarkType::None => "NONE",
            MarkType::Solid => "Solid",
            MarkType::Broken => "Broken",
            MarkType::SolidSolid => "SolidSolid",
            MarkType::SolidBroken => "SolidBroken",
            MarkType::BrokenSolid => "BrokenSolid",
            MarkType::BrokenBroken => "BrokenBroken",
            MarkType::BottsDots => "BottsDots",
            MarkType::Grass => "Grass",
            MarkType::Curb => "Curb",
            MarkType::Other => "Other",
        }
    }
    /// The OpenDRIVE attribute value.
    pub fn xodr_name(self) -> &'static str {
        match self {
            MarkType::None => "none",
            MarkType::Solid => "solid",
            MarkType::Broken => "broken",
            MarkType::SolidSolid => "solid solid",
            MarkType::SolidBroken => "solid broken",
            MarkType::BrokenSolid => "broken solid",
            MarkType::BrokenBroken => "broken broken",
            MarkType::BottsDots => "botts dots",
            MarkType::Grass => "grass",
            MarkType::Curb => "curb",
            MarkType::Other => "custom",
        }
    }
    pub fn is_broken(self) -> bool {
        matches!(
            self,
            MarkType::Broken | MarkType::BrokenBroken | MarkType::BottsDots
        )
    }
}

/// One roadMark record of a lane (its outer edge), valid from `s_offset` in the section.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadMark {
    pub s_offset: f64,
    pub kind: MarkType,
    pub color: String,
    pub width: f64,
    /// laneChange attribute: "none", "increase", "decrease", "both".
    pub lane_change: String,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Lane {
    pub id: i32,
    pub kind: LaneType,
    /// Width records, `s` relative to the section start.
    pub widths: Vec<Cubic>,
    /// Border records (outer edge t), used when there are no widths.
    pub borders: Vec<Cubic>,
    pub marks: Vec<RoadMark>,
    pub predecessor: Option<i32>,
    pub successor: Option<i32>,
}

impl Lane {
    /// The road mark in force at `ds` from the section start.
    pub fn mark_at(&self, ds: f64) -> Option<&RoadMark> {
        record_at(&self.marks, ds, |m| m.s_offset)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct LaneSection {
    pub s: f64,
    /// Where the section ends (the next section's s, or the road length).
    pub end: f64,
    /// All lanes including the centre lane 0, sorted by id, descending (left to right).
    pub lanes: Vec<Lane>,
}

impl LaneSection {
    pub fn lane(&self, id: i32) -> Option<&Lane> {
        self.lanes.iter().find(|l| l.id == id)
    }

    /// Width and its slope of lane `id` at road position `s`.
    pub fn width(&self, lane: &Lane, s: f64) -> (f64, f64) {
        let ds = s - self.s;
        if !lane.widths.is_empty() {
            return piecewise(&lane.widths, ds);
        }
        if lane.borders.is_empty() {
            return (0.0, 0.0);
        }
        // Border gives the outer edge's |t|; width is that minus the inner edge.
        let (outer, outer_slope) = piecewise(&lane.borders, ds);
        let inner_id = lane.id - lane.id.signum();
        let (inner, inner_slope) = match self.lane(inner_id) {
            Some(inner) if inner_id != 0 => self.edge(inner, s),
            _ => (0.0, 0.0),
        };
        (outer.abs() - inner, outer_slope.abs() - inner_slope)
    }

    /// |t| of the outer edge of `lane` from the centre lane, and its slope, at `s`.
    pub fn edge(&self, lane: &Lane, s: f64) -> (f64, f64) {
        let (mut t, mut dt) = (0.0, 0.0);
        let sign = lane.id.signum();
        let mut id = sign;
        while id.abs() <= lane.id.abs() {
            if let Some(l) = self.lane(id) {
                let (w, dw) = self.width(l, s);
                t += w;
                dt += dw;
            }
            id += sign;
        }
        (t, dt)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElementType {
    Road,
    Junction,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Contact {
    Start,
    End,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadLink {
    pub element: ElementType,
    pub id: i64,
    pub contact: Option<Contact>,
}

/// A signal placed along a road (traffic lights are those CARLA calls type 1000001).
#[derive(Debug, Clone, PartialEq)]
pub struct Signal {
    pub id: i64,
    pub name: String,
    pub s: f64,
    pub t: f64,
    pub dynamic: bool,
    pub orientation: String,
    pub kind: String,
    pub subtype: String,
    /// Position in the map frame, filled by the loader.
    pub x: f64,
    pub y: f64,
}

impl Signal {
    pub fn is_traffic_light(&self) -> bool {
        self.kind == "1000001" || (self.dynamic && self.name.to_ascii_lowercase().contains("light"))
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    pub id: i64,
    pub name: String,
    pub length: f64,
    /// The junction this road belongs to (a connecting road), if any.
    pub junction: Option<i64>,
    pub predecessor: Option<RoadLink>,
    pub successor: Option<RoadLink>,
    pub plan_view: Vec<Geometry>,
    pub lane_offsets: Vec<Cubic>,
    pub sections: Vec<LaneSection>,
    pub signals: Vec<Signal>,
    /// Whether an elevation record has a quadratic or cubic term. The world is flat; CARLA
    /// indexes such a road's lanes as curves, and `carla_compat` does as CARLA does.
    pub curved_elevation: bool,
    /// Line of the <road> element in its file.
    pub line: u32,
}

impl Road {
    /// Pose of the reference line at `s` (clamped to the road).
    pub fn reference_pose(&self, s: f64) -> Pose {
        let s = s.clamp(0.0, self.length);
        let g = record_at(&self.plan_view, s, |g| g.s).expect("a road has geometry");
        g.pose_at((s - g.s).min(g.length))
    }

    /// Curvature of the reference line at `s`.
    pub fn reference_curvature(&self, s: f64) -> f64 {
        let s = s.clamp(0.0, self.length);
        let g = record_at(&self.plan_view, s, |g| g.s).expect("a road has geometry");
        g.curvature_at((s - g.s).min(g.length))
    }

    /// Index of the lane section in force at `s`.
    pub fn section_index(&self, s: f64) -> usize {
        self.sections
            .partition_point(|sec| sec.s <= s)
            .saturating_sub(1)
    }

    pub fn lane_offset(&self, s: f64) -> (f64, f64) {
        piecewise(&self.lane_offsets, s)
    }

    /// Signed t of the centre of lane `id` of section `section` at `s`, and its slope.
    pub fn lane_centre_t(&self, section: usize, lane_id: i32, s: f64) -> Option<(f64, f64)> {
        self.lane_t(section, lane_id, s, 0.5)
    }

    /// Signed t of a point across lane `id`: `frac` 0 at its inner edge, 1 at its outer.
    /// At its section's end a lane keeps the lane offset in force inside the section: an
    /// offset record that starts with the next section (Town06 shifts its lanes so) moves
    /// the next section's lanes, not this one's end.
    pub fn lane_t(&self, section: usize, lane_id: i32, s: f64, frac: f64) -> Option<(f64, f64)> {
        let sec = self.sections.get(section)?;
        let inside = if section + 1 < self.sections.len() && s >= sec.end {
            sec.end.next_down()
        } else {
            s
        };
        let (off, doff) = self.lane_offset(inside);
        if lane_id == 0 {
            return Some((off, doff));
        }
        let lane = sec.lane(lane_id)?;
        let (outer, douter) = sec.edge(lane, s);
        let (w, dw) = sec.width(lane, s);
        let across = outer - (1.0 - frac) * w;
        let dacross = douter - (1.0 - frac) * dw;
        let sign = lane_id.signum() as f64;
        Some((off + sign * across, doff + sign * dacross))
    }

    /// The point at (s, t) in the map frame, with the reference line's heading.
    pub fn point_at(&self, s: f64, t: f64) -> Pose {
        let r = self.reference_pose(s);
        let (sin, cos) = r.heading.sin_cos();
        Pose {
            x: r.x - sin * t,
            y: r.y + cos * t,
            heading: r.heading,
        }
    }
}

/// A connection of a junction: from an incoming road into a connecting road.
#[derive(Debug, Clone, PartialEq)]
pub struct Connection {
    pub id: i64,
    pub incoming_road: i64,
    pub connecting_road: i64,
    pub contact: Contact,
    /// (from lane of the incoming road, to lane of the connecting road)
    pub lane_links: Vec<(i32, i32)>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Junction {
    pub id: i64,
    pub name: String,
    pub connections: Vec<Connection>,
    pub line: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cubic_value_and_slope() {
        let c = Cubic {
            s: 2.0,
            a: 1.0,
            b: 2.0,
            c: 3.0,
            d: 4.0,
        };
        // ds = 1: 1 + 2 + 3 + 4 = 10; slope 2 + 6 + 12 = 20
        assert_eq!(c.value(3.0), 10.0);
        assert_eq!(c.slope(3.0), 20.0);
    }

    #[test]
    fn record_at_picks_last_started() {
        let v = [0.0, 5.0, 10.0];
        assert_eq!(record_at(&v, 7.0, |x| *x), Some(&5.0));
        assert_eq!(record_at(&v, 10.0, |x| *x), Some(&10.0));
        assert_eq!(record_at(&v, -1.0, |x| *x), Some(&0.0));
    }

    #[test]
    fn mark_names_round_trip() {
        for name in [
            "solid",
            "broken",
            "solid solid",
            "botts dots",
            "curb",
            "none",
        ] {
            assert_eq!(MarkType::parse(name).xodr_name(), name);
        }
    }
}
