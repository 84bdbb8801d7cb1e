//! The semantic classes of the bird's-eye view, and their colours in CARLA's CityScapes
//! palette (classes CARLA does not have take colours of that family).

/// One class id per pixel.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Class {
    OffRoad = 0,
    Road = 1,
    BrokenMarking = 2,
    SolidMarking = 3,
    Route = 4,
    Ego = 5,
    Vehicle = 6,
    Obstacle = 7,
    RedLight = 8,
    YellowLight = 9,
    GreenLight = 10,
}

pub const NUM_CLASSES: usize = 11;

pub const NAMES: [&str; NUM_CLASSES] = [
    "sidewalk/off-road",
    "road",
    "broken marking",
    "solid marking",
    "planned route",
    "ego",
    "vehicle",
    "obstacle",
    "red light",
    "yellow light",
    "green light",
];

/// RGB of each class: road, sidewalk, road line, car, traffic light as CARLA's CityScapes
/// palette has them.
pub const PALETTE: [[u8; 3]; NUM_CLASSES] = [
    [244, 35, 232],
    [128, 64, 128],
    [157, 234, 50],
    [255, 255, 255],
    [70, 130, 180],
    [220, 20, 60],
    [0, 0, 142],
    [0, 60, 100],
    [255, 0, 0],
    [250, 170, 30],
    [0, 220, 0],
];

/// Class ids to RGB bytes (H x W x 3).
pub fn to_rgb(ids: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(ids.len() * 3);
    for &c in ids {
        out.extend_from_slice(&PALETTE[(c as usize).min(NUM_CLASSES - 1)]);
    }
    out
}

/// Class ids to one-hot channels (NUM_CLASSES x H x W, channel-major), as f32.
pub fn to_one_hot(ids: &[u8]) -> Vec<f32> {
    let n = ids.len();
    let mut out = vec![0.0; NUM_CLASSES * n];
    for (i, &c) in ids.iter().enumerate() {
        out[(c as usize).min(NUM_CLASSES - 1) * n + i] = 1.0;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_hot_and_rgb() {
        let ids = [0u8, 1, 6];
        let oh = to_one_hot(&ids);
        assert_eq!(oh.len(), 33);
        assert_eq!(oh[0], 1.0); // class 0 at pixel 0
        assert_eq!(oh[3 + 1], 1.0); // class 1 at pixel 1
        assert_eq!(oh[6 * 3 + 2], 1.0); // class 6 at pixel 2
        assert_eq!(oh.iter().sum::<f32>(), 3.0);
        assert_eq!(&to_rgb(&ids)[6..9], &[0, 0, 142]);
    }
}
