//! Malformed maps give errors that name the file, the place and the problem; never a panic.

mod common;

use indrive_world::map::towns;
use indrive_world::RoadMap;
use proptest::prelude::*;

fn err(text: &str) -> String {
    match RoadMap::from_xodr(text, "bad.xodr") {
        Ok(_) => panic!("accepted a bad map"),
        Err(e) => e.to_string(),
    }
}

/// A small valid map: one straight road with a lane each way.
fn one_road(geometry: &str, length: &str) -> String {
    format!(
        r#"<?xml version="1.0"?>
<OpenDRIVE>
  <header revMajor="1" revMinor="4"/>
  <road id="1" length="{length}" junction="-1">
    <link><successor elementType="road" elementId="1" contactPoint="start"/></link>
    <planView>
      <geometry s="0" x="0" y="0" hdg="0" length="{length}">{geometry}</geometry>
    </planView>
    <lanes>
      <laneSection s="0">
        <left><lane id="1" type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/></lane></left>
        <center><lane id="0" type="none"/></center>
        <right><lane id="-1" type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/></lane></right>
      </laneSection>
    </lanes>
  </road>
</OpenDRIVE>
"#
    )
}

#[test]
fn the_template_is_valid() {
    let m = RoadMap::from_xodr(&one_road("<line/>", "50"), "ok.xodr").unwrap();
    assert_eq!(m.graph.lanes.len(), 2);
}

#[test]
fn empty_file() {
    assert_eq!(err(""), "bad.xodr: the file is empty");
    assert_eq!(err("  \n "), "bad.xodr: the file is empty");
}

#[test]
fn not_xml() {
    let e = err("this is not\nan OpenDRIVE file");
    assert!(e.starts_with("bad.xodr:1: not well-formed XML"), "{e}");
}

#[test]
fn wrong_root() {
    let e = err("<?xml version=\"1.0\"?>\n<svg></svg>");
    assert!(
        e.contains("bad.xodr:2") && e.contains("expected <OpenDRIVE>"),
        "{e}"
    );
}

#[test]
fn truncated_file_names_a_line() {
    let text = one_road("<line/>", "50");
    let cut = &text[..text.len() / 2];
    let e = err(cut);
    assert!(
        e.starts_with("bad.xodr:") && e.contains("not well-formed XML"),
        "{e}"
    );
}

#[test]
fn unknown_geometry() {
    let e = err(&one_road("<clothoid2 a=\"1\"/>", "50"));
    assert!(
        e.contains("bad.xodr:7: road 1 / planView / geometry: unknown geometry type <clothoid2>"),
        "{e}"
    );
}

#[test]
fn missing_geometry_shape() {
    let e = err(&one_road("", "50"));
    assert!(
        e.contains("road 1 / planView / geometry") && e.contains("no shape"),
        "{e}"
    );
}

#[test]
fn zero_and_negative_lengths() {
    let e = err(&one_road("<line/>", "0"));
    assert!(
        e.contains("bad.xodr:4: road 1: length must be positive, got 0"),
        "{e}"
    );
    let e = err(&one_road("<line/>", "-5"));
    assert!(e.contains("length must be positive, got -5"), "{e}");
}

#[test]
fn nan_and_garbage_numbers() {
    let e = err(&one_road("<arc curvature=\"NaN\"/>", "50"));
    assert!(
        e.contains(
            "road 1 / planView / geometry / arc: attribute 'curvature' is not finite: 'NaN'"
        ),
        "{e}"
    );
    let e = err(&one_road("<arc curvature=\"0.1x\"/>", "50"));
    assert!(
        e.contains("attribute 'curvature' is not a number: '0.1x'"),
        "{e}"
    );
    let text = one_road("<line/>", "50").replace("a=\"3.5\"", "a=\"inf\"");
    assert!(err(&text).contains("is not finite"));
}

#[test]
fn dangling_road_link() {
    let text = one_road("<line/>", "50").replace("elementId=\"1\"", "elementId=\"77\"");
    let e = err(&text);
    assert!(
        e.contains("bad.xodr:4: road 1 / link / successor: links to road 77, which does not exist"),
        "{e}"
    );
}

#[test]
fn dangling_lane_link() {
    let text = one_road("<line/>", "50").replace(
        "<right><lane id=\"-1\" type=\"driving\">",
        "<right><lane id=\"-1\" type=\"driving\"><link><successor id=\"-4\"/></link>",
    );
    let e = err(&text);
    assert!(
        e.contains("lane -1 / link: links to lane -4 of road 1"),
        "{e}"
    );
}

#[test]
fn non_integer_ids_and_misplaced_lanes() {
    let text = one_road("<line/>", "50").replace("road id=\"1\"", "road id=\"main\"");
    assert!(err(&text).contains("attribute 'id' must be an integer"));
    let text = one_road("<line/>", "50").replace("<left><lane id=\"1\"", "<left><lane id=\"-7\"");
    assert!(err(&text).contains("lane id -7 does not belong in <left>"));
}

#[test]
fn dangling_junction_connection() {
    let text = one_road("<line/>", "50").replace(
        "</OpenDRIVE>",
        "<junction id=\"5\"><connection id=\"0\" incomingRoad=\"1\" connectingRoad=\"42\" contactPoint=\"start\"/></junction></OpenDRIVE>",
    );
    let e = err(&text);
    assert!(
        e.contains("junction 5 / connection 0: connectingRoad 42 does not exist"),
        "{e}"
    );
}

#[test]
fn unreadable_file_is_named() {
    let e = RoadMap::load(std::path::Path::new("/nonexistent/town.xodr")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/town.xodr: cannot read"),
        "{e}"
    );
}

/// Mutations of a real map: cut, deleted ranges, replaced bytes, duplicated chunks.
#[derive(Debug, Clone)]
enum Mutation {
    Truncate(usize),
    Delete(usize, usize),
    Replace(usize, u8),
    Duplicate(usize, usize),
    NumberTo(usize, &'static str),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), 1usize..200).prop_map(|(a, n)| Mutation::Delete(a, n)),
        (
            any::<usize>(),
            prop::sample::select(b"<>\"=/ -0.9eE\n".to_vec())
        )
            .prop_map(|(a, b)| Mutation::Replace(a, b)),
        (any::<usize>(), 1usize..400).prop_map(|(a, n)| Mutation::Duplicate(a, n)),
        (
            any::<usize>(),
            prop::sample::select(vec!["NaN", "-1", "0", "1e300", "-inf", "", "x", "99999"])
        )
            .prop_map(|(a, v)| Mutation::NumberTo(a, v)),
    ]
}

fn apply(text: &str, muts: &[Mutation]) -> String {
    let mut b = text.as_bytes().to_vec();
    for m in muts {
        let n = b.len().max(1);
        match *m {
            Mutation::Truncate(a) => b.truncate(a % n),
            Mutation::Delete(a, k) => {
                let a = a % n;
                let e = (a + k).min(b.len());
                b.drain(a.min(e)..e);
            }
            Mutation::Replace(a, c) => {
                if !b.is_empty() {
                    b[a % n] = c;
                }
            }
            Mutation::Duplicate(a, k) => {
                let a = a % n;
                let e = (a + k).min(b.len());
                let chunk = b[a.min(e)..e].to_vec();
                b.splice(e..e, chunk);
            }
            Mutation::NumberTo(a, v) => {
                // Replace the value of the attribute nearest after position a.
                let a = a % n;
                if let Some(q) = b[a..].iter().position(|&c| c == b'"') {
                    let start = a + q + 1;
                    if let Some(len) = b[start..].iter().position(|&c| c == b'"') {
                        b.splice(start..start + len, v.bytes());
                    }
                }
            }
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn mutated_builtin_town_never_panics(muts in prop::collection::vec(mutation(), 1..4)) {
        let text = towns::xodr("town-unseen").unwrap();
        let bad = apply(&text, &muts);
        if let Err(e) = RoadMap::from_xodr(&bad, "mutated.xodr") {
            prop_assert!(e.to_string().starts_with("mutated.xodr"));
        }
    }

    #[test]
    #[cfg_attr(shared_absent, ignore = "../shared (CARLA's maps) is absent")]
    fn mutated_carla_town_never_panics(muts in prop::collection::vec(mutation(), 1..4)) {
        let Some(shared) = common::shared_dir() else { return Ok(()) };
        let text = std::fs::read_to_string(shared.join("maps/Town02.xodr")).unwrap();
        let bad = apply(&text, &muts);
        if let Ok(m) = RoadMap::from_xodr(&bad, "mutated.xodr") {
            // Whatever loads must answer queries without panicking too.
            let _ = m.generate_waypoints(5.0);
            let _ = m.topology();
            let _ = m.project(100.0, -100.0);
        }
    }
}
