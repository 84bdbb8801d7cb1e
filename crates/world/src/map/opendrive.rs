//! Reading OpenDRIVE 1.4 - 1.7 text into roads and junctions, with errors that say where.

use std::collections::{HashMap, HashSet};

use roxmltree::{Document, Node};

use super::error::MapError;
use super::geometry::{Geometry, Shape};
use super::road::{
    Connection, Contact, Cubic, ElementType, Junction, Lane, LaneSection, LaneType, MarkType, Road,
    RoadLink, RoadMark, Signal,
};

/// Longest road or geometry accepted: far beyond any town, short enough that a corrupt
/// length cannot make the loader sample for hours.
pub const MAX_LENGTH_M: f64 = 50_000.0;
/// Largest coordinate accepted (the map frame is local; CARLA's towns stay within 1 km).
pub const MAX_COORD_M: f64 = 1.0e6;

/// An OpenDRIVE file as read: header facts, roads and junctions, checked for consistency.
#[derive(Debug, Clone)]
pub struct OpenDrive {
    pub rev_major: u32,
    pub rev_minor: u32,
    pub name: String,
    pub roads: Vec<Road>,
    pub junctions: Vec<Junction>,
}

struct Reader<'a> {
    file: &'a str,
    /// Byte offsets where lines start: line numbers by binary search, not by rescanning
    /// the text (roxmltree's `text_pos_at` walks from the start each time).
    line_starts: Vec<usize>,
}

impl<'a> Reader<'a> {
    fn line(&self, node: Node) -> u32 {
        self.line_starts
            .partition_point(|&o| o <= node.range().start) as u32
    }

    fn err(&self, node: Node, element: &str, problem: impl Into<String>) -> MapError {
        MapError::new(self.file, Some(self.line(node)), element, problem)
    }

    fn f64_or(
        &self,
        node: Node,
        name: &str,
        default: Option<f64>,
        el: &str,
    ) -> Result<f64, MapError> {
        match node.attribute(name) {
            None => {
                default.ok_or_else(|| self.err(node, el, format!("missing attribute '{name}'")))
            }
            Some(text) => {
                let v: f64 = text.trim().parse().map_err(|_| {
                    self.err(
                        node,
                        el,
                        format!("attribute '{name}' is not a number: '{text}'"),
                    )
                })?;
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(self.err(
                        node,
                        el,
                        format!("attribute '{name}' is not finite: '{text}'"),
                    ))
                }
            }
        }
    }

    fn f64(&self, node: Node, name: &str, el: &str) -> Result<f64, MapError> {
        self.f64_or(node, name, None, el)
    }

    fn int(&self, node: Node, name: &str, el: &str) -> Result<i64, MapError> {
        let text = node
            .attribute(name)
            .ok_or_else(|| self.err(node, el, format!("missing attribute '{name}'")))?;
        text.trim().parse().map_err(|_| {
            self.err(
                node,
                el,
                format!("attribute '{name}' must be an integer (as CARLA requires), got '{text}'"),
            )
        })
    }

    fn cubic(&self, node: Node, s_attr: &str, el: &str) -> Result<Cubic, MapError> {
        Ok(Cubic {
            s: self.f64(node, s_attr, el)?,
            a: self.f64_or(node, "a", Some(0.0), el)?,
            b: self.f64_or(node, "b", Some(0.0), el)?,
            c: self.f64_or(node, "c", Some(0.0), el)?,
            d: self.f64_or(node, "d", Some(0.0), el)?,
        })
    }

    fn contact(&self, node: Node, el: &str) -> Result<Option<Contact>, MapError> {
        match node.attribute("contactPoint") {
            None => Ok(None),
            Some("start") => Ok(Some(Contact::Start)),
            Some("end") => Ok(Some(Contact::End)),
            Some(other) => Err(self.err(
                node,
                el,
                format!("contactPoint must be start or end, got '{other}'"),
            )),
        }
    }
}

fn children<'a, 'input>(
    node: Node<'a, 'input>,
    tag: &'a str,
) -> impl Iterator<Item = Node<'a, 'input>> + 'a {
    node.children()
        .filter(move |c| c.is_element() && c.tag_name().name() == tag)
}

fn child<'a, 'input>(node: Node<'a, 'input>, tag: &str) -> Option<Node<'a, 'input>> {
    node.children()
        .find(|c| c.is_element() && c.tag_name().name() == tag)
}

/// Parses and checks OpenDRIVE text. `file` names it in errors.
pub fn parse(text: &str, file: &str) -> Result<OpenDrive, MapError> {
    if text.trim().is_empty() {
        return Err(MapError::new(file, None, "", "the file is empty"));
    }
    let doc = Document::parse(text).map_err(|e| {
        let pos = e.pos();
        MapError::new(file, Some(pos.row), "", format!("not well-formed XML: {e}"))
    })?;
    let line_starts = std::iter::once(0)
        .chain(
            text.bytes()
                .enumerate()
                .filter(|&(_, b)| b == b'\n')
                .map(|(i, _)| i + 1),
        )
        .collect();
    let rd = Reader { file, line_starts };
    let root = doc.root_element();
    if root.tag_name().name() != "OpenDRIVE" {
        return Err(rd.err(
            root,
            "",
            format!(
                "root element is <{}>, expected <OpenDRIVE>",
                root.tag_name().name()
            ),
        ));
    }
    let (mut rev_major, mut rev_minor, mut name) = (1, 4, String::new());
    if let Some(h) = child(root, "header") {
        rev_major = h
            .attribute("revMajor")
            .and_then(|v| v.parse().ok())
            .unwrap_or(1);
        rev_minor = h
            .attribute("revMinor")
            .and_then(|v| v.parse().ok())
            .unwrap_or(4);
        name = h.attribute("name").unwrap_or("").to_string();
    }
    let mut roads = Vec::new();
    for node in children(root, "road") {
        roads.push(parse_road(&rd, node)?);
    }
    if roads.is_empty() {
        return Err(rd.err(root, "OpenDRIVE", "the map has no <road>"));
    }
    let mut junctions = Vec::new();
    for node in children(root, "junction") {
        junctions.push(parse_junction(&rd, node)?);
    }
    let od = OpenDrive {
        rev_major,
        rev_minor,
        name,
        roads,
        junctions,
    };
    check_links(&od, file)?;
    Ok(od)
}

fn parse_road(rd: &Reader, node: Node) -> Result<Road, MapError> {
    let id = rd.int(node, "id", "road")?;
    let el = format!("road {id}");
    let length = rd.f64(node, "length", &el)?;
    if length <= 0.0 {
        return Err(rd.err(node, &el, format!("length must be positive, got {length}")));
    }
    if length > MAX_LENGTH_M {
        return Err(rd.err(
            node,
            &el,
            format!("length {length} m is beyond the {MAX_LENGTH_M} m this loader accepts"),
        ));
    }
    let junction = match node.attribute("junction").map(str::trim) {
        None | Some("-1") | Some("") => None,
        Some(_) => Some(rd.int(node, "junction", &el)?),
    };
    let (mut predecessor, mut successor) = (None, None);
    if let Some(link) = child(node, "link") {
        for (tag, slot) in [
            ("predecessor", &mut predecessor),
            ("successor", &mut successor),
        ] {
            if let Some(n) = child(link, tag) {
                let lel = format!("{el} / link / {tag}");
                let element = match n.attribute("elementType") {
                    Some("road") => ElementType::Road,
                    Some("junction") => ElementType::Junction,
                    other => {
                        return Err(rd.err(
                            n,
                            &lel,
                            format!("elementType must be road or junction, got {other:?}"),
                        ))
                    }
                };
                *slot = Some(RoadLink {
                    element,
                    id: rd.int(n, "elementId", &lel)?,
                    contact: rd.contact(n, &lel)?,
                });
            }
        }
    }
    let plan = child(node, "planView").ok_or_else(|| rd.err(node, &el, "no <planView>"))?;
    let mut plan_view = Vec::new();
    for g in children(plan, "geometry") {
        plan_view.push(parse_geometry(rd, g, &el)?);
    }
    if plan_view.is_empty() {
        return Err(rd.err(plan, &format!("{el} / planView"), "no <geometry>"));
    }
    plan_view.sort_by(|a, b| a.s.total_cmp(&b.s));
    // Elevation and superelevation are read (and checked) but the world is flat; only
    // whether the elevation bends is kept, since CARLA's lane index treats such lanes as
    // curved.
    let mut curved_elevation = false;
    for (outer, inner) in [
        ("elevationProfile", "elevation"),
        ("lateralProfile", "superelevation"),
    ] {
        if let Some(p) = child(node, outer) {
            for e in children(p, inner) {
                let c = rd.cubic(e, "s", &format!("{el} / {inner}"))?;
                if inner == "elevation" && (c.c != 0.0 || c.d != 0.0) {
                    curved_elevation = true;
                }
            }
        }
    }
    let lanes = child(node, "lanes").ok_or_else(|| rd.err(node, &el, "no <lanes>"))?;
    let mut lane_offsets = Vec::new();
    for o in children(lanes, "laneOffset") {
        lane_offsets.push(rd.cubic(o, "s", &format!("{el} / laneOffset"))?);
    }
    lane_offsets.sort_by(|a, b| a.s.total_cmp(&b.s));
    let mut sections = Vec::new();
    for (i, sec) in children(lanes, "laneSection").enumerate() {
        sections.push(parse_section(rd, sec, &format!("{el} / laneSection {i}"))?);
    }
    if sections.is_empty() {
        return Err(rd.err(lanes, &format!("{el} / lanes"), "no <laneSection>"));
    }
    sections.sort_by(|a, b| a.s.total_cmp(&b.s));
    for i in 0..sections.len() {
        sections[i].end = sections.get(i + 1).map_or(length, |n| n.s);
    }
    let mut signals = Vec::new();
    if let Some(sigs) = child(node, "signals") {
        for sn in children(sigs, "signal") {
            let sel = format!("{el} / signal");
            signals.push(Signal {
                id: rd.int(sn, "id", &sel)?,
                name: sn.attribute("name").unwrap_or("").to_string(),
                s: rd.f64(sn, "s", &sel)?,
                t: rd.f64_or(sn, "t", Some(0.0), &sel)?,
                dynamic: sn.attribute("dynamic") == Some("yes"),
                orientation: sn.attribute("orientation").unwrap_or("+").to_string(),
                kind: sn.attribute("type").unwrap_or("").to_string(),
                subtype: sn.attribute("subtype").unwrap_or("").to_string(),
                x: 0.0,
                y: 0.0,
            });
        }
    }
    let mut road = Road {
        id,
        name: node.attribute("name").unwrap_or("").to_string(),
        length,
        junction,
        predecessor,
        successor,
        plan_view,
        lane_offsets,
        sections,
        signals,
        curved_elevation,
        line: rd.line(node),
    };
    let placed: Vec<(f64, f64)> = road
        .signals
        .iter()
        .map(|s| {
            let p = road.point_at(s.s, s.t);
            (p.x, p.y)
        })
        .collect();
    for (sig, (x, y)) in road.signals.iter_mut().zip(placed) {
        sig.x = x;
        sig.y = y;
    }
    Ok(road)
}

fn parse_geometry(rd: &Reader, g: Node, road_el: &str) -> Result<Geometry, MapError> {
    let el = format!("{road_el} / planView / geometry");
    let s = rd.f64(g, "s", &el)?;
    let x = rd.f64(g, "x", &el)?;
    let y = rd.f64(g, "y", &el)?;
    let hdg = rd.f64(g, "hdg", &el)?;
    let length = rd.f64(g, "length", &el)?;
    if length <= 0.0 {
        return Err(rd.err(g, &el, format!("length must be positive, got {length}")));
    }
    if length > MAX_LENGTH_M {
        return Err(rd.err(
            g,
            &el,
            format!("length {length} m is beyond the {MAX_LENGTH_M} m this loader accepts"),
        ));
    }
    for (name, v) in [("x", x), ("y", y)] {
        if v.abs() > MAX_COORD_M {
            return Err(rd.err(g, &el, format!("{name} = {v} is beyond +-{MAX_COORD_M} m")));
        }
    }
    let shape = g
        .children()
        .find(|c| c.is_element())
        .ok_or_else(|| rd.err(g, &el, "no shape (line, arc, spiral, poly3 or paramPoly3)"))?;
    let sel = format!("{el} / {}", shape.tag_name().name());
    Ok(match shape.tag_name().name() {
        "line" => Geometry::simple(s, x, y, hdg, length, Shape::Line),
        "arc" => Geometry::simple(
            s,
            x,
            y,
            hdg,
            length,
            Shape::Arc {
                curvature: rd.f64(shape, "curvature", &sel)?,
            },
        ),
        "spiral" => Geometry::simple(
            s,
            x,
            y,
            hdg,
            length,
            Shape::Spiral {
                curv_start: rd.f64(shape, "curvStart", &sel)?,
                curv_end: rd.f64(shape, "curvEnd", &sel)?,
            },
        ),
        "poly3" => {
            let c = [
                rd.f64(shape, "a", &sel)?,
                rd.f64(shape, "b", &sel)?,
                rd.f64(shape, "c", &sel)?,
                rd.f64(shape, "d", &sel)?,
            ];
            Geometry::poly3(s, x, y, hdg, length, c)
        }
        "paramPoly3" => {
            let mut u = [0.0; 4];
            let mut v = [0.0; 4];
            for (i, k) in ["a", "b", "c", "d"].iter().enumerate() {
                u[i] = rd.f64(shape, &format!("{k}U"), &sel)?;
                v[i] = rd.f64(shape, &format!("{k}V"), &sel)?;
            }
            let normalized = match shape.attribute("pRange") {
                None | Some("normalized") => true,
                Some("arcLength") => false,
                Some(other) => {
                    return Err(rd.err(
                        shape,
                        &sel,
                        format!("pRange must be arcLength or normalized, got '{other}'"),
                    ))
                }
            };
            Geometry::param_poly3(s, x, y, hdg, length, u, v, normalized)
        }
        other => return Err(rd.err(shape, &el, format!("unknown geometry type <{other}>"))),
    })
}

fn parse_section(rd: &Reader, sec: Node, el: &str) -> Result<LaneSection, MapError> {
    let s = rd.f64(sec, "s", el)?;
    let mut lanes = Vec::new();
    let mut seen = HashSet::new();
    for side in ["left", "center", "right"] {
        for group in children(sec, side) {
            for ln in children(group, "lane") {
                let id = rd.int(ln, "id", &format!("{el} / lane"))?;
                let lel = format!("{el} / lane {id}");
                let id = i32::try_from(id).map_err(|_| rd.err(ln, &lel, "lane id out of range"))?;
                let ok_side = match side {
                    "left" => id > 0,
                    "right" => id < 0,
                    _ => id == 0,
                };
                if !ok_side {
                    return Err(rd.err(
                        ln,
                        &lel,
                        format!("lane id {id} does not belong in <{side}>"),
                    ));
                }
                if !seen.insert(id) {
                    return Err(rd.err(ln, &lel, "lane id appears twice in the section"));
                }
                lanes.push(parse_lane(rd, ln, id, &lel)?);
            }
        }
    }
    if !seen.contains(&0) {
        // Some writers omit the centre lane; it carries only marks, so supply an empty one.
        lanes.push(Lane {
            id: 0,
            kind: LaneType::None,
            widths: vec![],
            borders: vec![],
            marks: vec![],
            predecessor: None,
            successor: None,
        });
    }
    lanes.sort_by_key(|l| std::cmp::Reverse(l.id));
    Ok(LaneSection { s, end: s, lanes })
}

fn parse_lane(rd: &Reader, ln: Node, id: i32, el: &str) -> Result<Lane, MapError> {
    let kind = LaneType::parse(ln.attribute("type").unwrap_or("none"));
    let (mut predecessor, mut successor) = (None, None);
    if let Some(link) = child(ln, "link") {
        if let Some(p) = child(link, "predecessor") {
            predecessor = Some(rd.int(p, "id", &format!("{el} / link / predecessor"))? as i32);
        }
        if let Some(p) = child(link, "successor") {
            successor = Some(rd.int(p, "id", &format!("{el} / link / successor"))? as i32);
        }
    }
    let mut widths = Vec::new();
    for w in children(ln, "width") {
        widths.push(rd.cubic(w, "sOffset", &format!("{el} / width"))?);
    }
    let mut borders = Vec::new();
    for w in children(ln, "border") {
        borders.push(rd.cubic(w, "sOffset", &format!("{el} / border"))?);
    }
    widths.sort_by(|a, b| a.s.total_cmp(&b.s));
    borders.sort_by(|a, b| a.s.total_cmp(&b.s));
    let mut marks = Vec::new();
    for m in children(ln, "roadMark") {
        let mel = format!("{el} / roadMark");
        marks.push(RoadMark {
            s_offset: rd.f64_or(m, "sOffset", Some(0.0), &mel)?,
            kind: MarkType::parse(m.attribute("type").unwrap_or("none")),
            color: m.attribute("color").unwrap_or("standard").to_string(),
            width: rd.f64_or(m, "width", Some(0.15), &mel)?,
            lane_change: m.attribute("laneChange").unwrap_or("both").to_string(),
        });
    }
    marks.sort_by(|a, b| a.s_offset.total_cmp(&b.s_offset));
    Ok(Lane {
        id,
        kind,
        widths,
        borders,
        marks,
        predecessor,
        successor,
    })
}

fn parse_junction(rd: &Reader, node: Node) -> Result<Junction, MapError> {
    let id = rd.int(node, "id", "junction")?;
    let el = format!("junction {id}");
    let mut connections = Vec::new();
    for c in children(node, "connection") {
        let cel = format!("{el} / connection");
        let contact = rd
            .contact(c, &cel)?
            .ok_or_else(|| rd.err(c, &cel, "missing attribute 'contactPoint'"))?;
        let mut lane_links = Vec::new();
        for l in children(c, "laneLink") {
            let lel = format!("{cel} / laneLink");
            lane_links.push((
                rd.int(l, "from", &lel)? as i32,
                rd.int(l, "to", &lel)? as i32,
            ));
        }
        connections.push(Connection {
            id: rd.int(c, "id", &cel)?,
            incoming_road: rd.int(c, "incomingRoad", &cel)?,
            connecting_road: rd.int(c, "connectingRoad", &cel)?,
            contact,
            lane_links,
        });
    }
    Ok(Junction {
        id,
        name: node.attribute("name").unwrap_or("").to_string(),
        connections,
        line: rd.line(node),
    })
}

/// Every link must point at something that exists.
fn check_links(od: &OpenDrive, file: &str) -> Result<(), MapError> {
    let mut roads: HashMap<i64, &Road> = HashMap::new();
    for r in &od.roads {
        if roads.insert(r.id, r).is_some() {
            return Err(MapError::new(
                file,
                Some(r.line),
                format!("road {}", r.id),
                "road id appears twice",
            ));
        }
    }
    let junctions: HashMap<i64, &Junction> = od.junctions.iter().map(|j| (j.id, j)).collect();
    for r in &od.roads {
        for (what, link) in [("predecessor", r.predecessor), ("successor", r.successor)] {
            let Some(link) = link else { continue };
            let exists = match link.element {
                ElementType::Road => roads.contains_key(&link.id),
                ElementType::Junction => junctions.contains_key(&link.id),
            };
            if !exists {
                let kind = if link.element == ElementType::Road {
                    "road"
                } else {
                    "junction"
                };
                return Err(MapError::new(
                    file,
                    Some(r.line),
                    format!("road {} / link / {what}", r.id),
                    format!("links to {kind} {}, which does not exist", link.id),
                ));
            }
        }
        if let Some(j) = r.junction {
            if !junctions.contains_key(&j) {
                return Err(MapError::new(
                    file,
                    Some(r.line),
                    format!("road {}", r.id),
                    format!("belongs to junction {j}, which does not exist"),
                ));
            }
        }
    }
    for j in &od.junctions {
        for c in &j.connections {
            for (what, rid) in [
                ("incomingRoad", c.incoming_road),
                ("connectingRoad", c.connecting_road),
            ] {
                let Some(road) = roads.get(&rid) else {
                    return Err(MapError::new(
                        file,
                        Some(j.line),
                        format!("junction {} / connection {}", j.id, c.id),
                        format!("{what} {rid} does not exist"),
                    ));
                };
                let sec = if what == "incomingRoad" {
                    None
                } else {
                    Some(match c.contact {
                        Contact::Start => &road.sections[0],
                        Contact::End => road.sections.last().unwrap(),
                    })
                };
                for &(from, to) in &c.lane_links {
                    let ok = match sec {
                        Some(sec) => sec.lane(to).is_some(),
                        None => road.sections.iter().any(|s| s.lane(from).is_some()),
                    };
                    if !ok {
                        let lane = if sec.is_some() { to } else { from };
                        return Err(MapError::new(
                            file,
                            Some(j.line),
                            format!("junction {} / connection {} / laneLink", j.id, c.id),
                            format!("lane {lane} does not exist on {what} {rid}"),
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}
