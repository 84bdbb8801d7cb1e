//! Writing roads and junctions as OpenDRIVE 1.4 text that CARLA and our loader both read.

use std::fmt::Write;

use super::geometry::Shape;
use super::road::{Contact, Cubic, ElementType, Junction, Road, RoadLink};

fn contact(c: Contact) -> &'static str {
    match c {
        Contact::Start => "start",
        Contact::End => "end",
    }
}

fn link(out: &mut String, tag: &str, l: &RoadLink) {
    let kind = match l.element {
        ElementType::Road => "road",
        ElementType::Junction => "junction",
    };
    let cp = l
        .contact
        .map(|c| format!(" contactPoint=\"{}\"", contact(c)))
        .unwrap_or_default();
    let _ = writeln!(
        out,
        "      <{tag} elementType=\"{kind}\" elementId=\"{}\"{cp}/>",
        l.id
    );
}

fn cubic(out: &mut String, indent: &str, tag: &str, s_attr: &str, c: &Cubic) {
    let _ = writeln!(
        out,
        "{indent}<{tag} {s_attr}=\"{:e}\" a=\"{:e}\" b=\"{:e}\" c=\"{:e}\" d=\"{:e}\"/>",
        c.s, c.a, c.b, c.c, c.d
    );
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('"', "&quot;")
}

/// OpenDRIVE text for `roads` and `junctions`, with one controller per junction grouping
/// the traffic lights of its approaches (`lights_by_junction`: junction id, signal ids).
pub fn to_xodr(
    name: &str,
    roads: &[Road],
    junctions: &[Junction],
    lights_by_junction: &[(i64, Vec<i64>)],
) -> String {
    let mut o = String::new();
    o.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<OpenDRIVE>\n");
    let _ = writeln!(
        o,
        "  <header revMajor=\"1\" revMinor=\"4\" name=\"{}\" version=\"1\" vendor=\"indrive\"/>",
        escape(name)
    );
    for r in roads {
        let _ = writeln!(
            o,
            "  <road name=\"{}\" length=\"{:e}\" id=\"{}\" junction=\"{}\">",
            escape(&r.name),
            r.length,
            r.id,
            r.junction.unwrap_or(-1)
        );
        o.push_str("    <link>\n");
        if let Some(l) = &r.predecessor {
            link(&mut o, "predecessor", l);
        }
        if let Some(l) = &r.successor {
            link(&mut o, "successor", l);
        }
        o.push_str("    </link>\n    <planView>\n");
        for g in &r.plan_view {
            let _ = write!(
                o,
                "      <geometry s=\"{:e}\" x=\"{:e}\" y=\"{:e}\" hdg=\"{:e}\" length=\"{:e}\">",
                g.s, g.x, g.y, g.hdg, g.length
            );
            match &g.shape {
                Shape::Line => o.push_str("<line/>"),
                Shape::Arc { curvature } => {
                    let _ = write!(o, "<arc curvature=\"{curvature:e}\"/>");
                }
                Shape::Spiral {
                    curv_start,
                    curv_end,
                } => {
                    let _ = write!(
                        o,
                        "<spiral curvStart=\"{curv_start:e}\" curvEnd=\"{curv_end:e}\"/>"
                    );
                }
                Shape::Poly3 { a, b, c, d, .. } => {
                    let _ = write!(
                        o,
                        "<poly3 a=\"{a:e}\" b=\"{b:e}\" c=\"{c:e}\" d=\"{d:e}\"/>"
                    );
                }
                Shape::ParamPoly3 {
                    u, v, normalized, ..
                } => {
                    let _ = write!(
                        o,
                        "<paramPoly3 aU=\"{:e}\" bU=\"{:e}\" cU=\"{:e}\" dU=\"{:e}\" aV=\"{:e}\" bV=\"{:e}\" cV=\"{:e}\" dV=\"{:e}\" pRange=\"{}\"/>",
                        u[0], u[1], u[2], u[3], v[0], v[1], v[2], v[3],
                        if *normalized { "normalized" } else { "arcLength" }
                    );
                }
            }
            o.push_str("</geometry>\n");
        }
        o.push_str("    </planView>\n");
        o.push_str("    <elevationProfile><elevation s=\"0\" a=\"0\" b=\"0\" c=\"0\" d=\"0\"/></elevationProfile>\n");
        o.push_str("    <lateralProfile/>\n    <lanes>\n");
        for c in &r.lane_offsets {
            cubic(&mut o, "      ", "laneOffset", "s", c);
        }
        for sec in &r.sections {
            let _ = writeln!(o, "      <laneSection s=\"{:e}\">", sec.s);
            for (side, pick) in [("left", 1), ("center", 0), ("right", -1)] {
                let lanes: Vec<_> = sec.lanes.iter().filter(|l| l.id.signum() == pick).collect();
                if lanes.is_empty() {
                    continue;
                }
                let _ = writeln!(o, "        <{side}>");
                for l in lanes {
                    let _ = writeln!(
                        o,
                        "          <lane id=\"{}\" type=\"{}\" level=\"false\">",
                        l.id,
                        l.kind.as_str()
                    );
                    if l.predecessor.is_some() || l.successor.is_some() {
                        o.push_str("            <link>");
                        if let Some(p) = l.predecessor {
                            let _ = write!(o, "<predecessor id=\"{p}\"/>");
                        }
                        if let Some(p) = l.successor {
                            let _ = write!(o, "<successor id=\"{p}\"/>");
                        }
                        o.push_str("</link>\n");
                    }
                    if l.id != 0 {
                        for w in &l.widths {
                            cubic(&mut o, "            ", "width", "sOffset", w);
                        }
                        for w in &l.borders {
                            cubic(&mut o, "            ", "border", "sOffset", w);
                        }
                    }
                    for m in &l.marks {
                        let _ = writeln!(
                            o,
                            "            <roadMark sOffset=\"{:e}\" type=\"{}\" color=\"{}\" width=\"{:e}\" laneChange=\"{}\"/>",
                            m.s_offset,
                            m.kind.xodr_name(),
                            escape(&m.color),
                            m.width,
                            escape(&m.lane_change)
                        );
                    }
                    o.push_str("          </lane>\n");
                }
                let _ = writeln!(o, "        </{side}>");
            }
            o.push_str("      </laneSection>\n");
        }
        o.push_str("    </lanes>\n");
        if !r.signals.is_empty() {
            o.push_str("    <signals>\n");
            for s in &r.signals {
                let _ = writeln!(
                    o,
                    "      <signal name=\"{}\" id=\"{}\" s=\"{:e}\" t=\"{:e}\" zOffset=\"0\" orientation=\"{}\" dynamic=\"{}\" country=\"OpenDRIVE\" type=\"{}\" subtype=\"{}\" value=\"-1\" height=\"1.2\" width=\"0.5\"/>",
                    escape(&s.name),
                    s.id,
                    s.s,
                    s.t,
                    escape(&s.orientation),
                    if s.dynamic { "yes" } else { "no" },
                    escape(&s.kind),
                    escape(&s.subtype)
                );
            }
            o.push_str("    </signals>\n");
        }
        o.push_str("  </road>\n");
    }
    for (jid, lights) in lights_by_junction {
        let _ = writeln!(
            o,
            "  <controller name=\"junction{jid}\" id=\"{jid}\" sequence=\"0\">"
        );
        for l in lights {
            let _ = writeln!(o, "    <control signalId=\"{l}\" type=\"0\"/>");
        }
        o.push_str("  </controller>\n");
    }
    for j in junctions {
        let _ = writeln!(
            o,
            "  <junction id=\"{}\" name=\"{}\">",
            j.id,
            escape(&j.name)
        );
        for c in &j.connections {
            let _ = writeln!(
                o,
                "    <connection id=\"{}\" incomingRoad=\"{}\" connectingRoad=\"{}\" contactPoint=\"{}\">",
                c.id,
                c.incoming_road,
                c.connecting_road,
                contact(c.contact)
            );
            for (f, t) in &c.lane_links {
                let _ = writeln!(o, "      <laneLink from=\"{f}\" to=\"{t}\"/>");
            }
            o.push_str("    </connection>\n");
        }
        o.push_str("  </junction>\n");
    }
    o.push_str("</OpenDRIVE>\n");
    o
}

#[cfg(test)]
mod tests {
    use crate::RoadMap;

    #[test]
    fn a_written_map_reads_back_the_same() {
        let text = crate::map::generate::generate_xodr(&Default::default(), "t");
        let a = RoadMap::from_xodr(&text, "a").unwrap();
        let again = super::to_xodr("t", &a.roads, &a.junctions, &[]);
        let b = RoadMap::from_xodr(&again, "b").unwrap();
        let (wa, wb) = (a.generate_waypoints(2.0), b.generate_waypoints(2.0));
        assert_eq!(wa.len(), wb.len());
        for (p, q) in wa.iter().zip(&wb) {
            assert!((p.x - q.x).abs() < 1e-9 && (p.y - q.y).abs() < 1e-9);
        }
        assert_eq!(a.topology().len(), b.topology().len());
    }
}
