//! Raw SemanticKITTI class ids used by the generator, and what the sensor sees of them.

/// Raw SemanticKITTI class ids (the values written to `.label` files).
pub mod class {
    /// car
    pub const CAR: u16 = 10;
    /// bicycle
    pub const BICYCLE: u16 = 11;
    /// motorcycle
    pub const MOTORCYCLE: u16 = 15;
    /// truck
    pub const TRUCK: u16 = 18;
    /// other-vehicle
    pub const OTHER_VEHICLE: u16 = 20;
    /// person
    pub const PERSON: u16 = 30;
    /// bicyclist
    pub const BICYCLIST: u16 = 31;
    /// road
    pub const ROAD: u16 = 40;
    /// parking
    pub const PARKING: u16 = 44;
    /// sidewalk
    pub const SIDEWALK: u16 = 48;
    /// building
    pub const BUILDING: u16 = 50;
    /// fence
    pub const FENCE: u16 = 51;
    /// lane-marking (mapped to road by the learning map)
    pub const LANE_MARKING: u16 = 60;
    /// vegetation
    pub const VEGETATION: u16 = 70;
    /// trunk
    pub const TRUNK: u16 = 71;
    /// terrain
    pub const TERRAIN: u16 = 72;
    /// pole
    pub const POLE: u16 = 80;
    /// traffic-sign
    pub const TRAFFIC_SIGN: u16 = 81;
    /// other-object
    pub const OTHER_OBJECT: u16 = 99;
    /// moving-car
    pub const MOVING_CAR: u16 = 252;
    /// moving-bicyclist
    pub const MOVING_BICYCLIST: u16 = 253;
    /// moving-person
    pub const MOVING_PERSON: u16 = 254;
    /// moving-truck
    pub const MOVING_TRUCK: u16 = 258;
    /// moving-other-vehicle
    pub const MOVING_OTHER_VEHICLE: u16 = 259;
}

/// Whether a raw id is one of SemanticKITTI's moving classes (252-259).
pub fn is_moving(raw: u16) -> bool {
    (252..=259).contains(&raw)
}

/// The moving counterpart of a static thing class (SemanticKITTI's 252-259).
pub fn moving_class(raw: u16) -> u16 {
    use class::*;
    match raw {
        CAR => MOVING_CAR,
        BICYCLIST | BICYCLE => MOVING_BICYCLIST,
        PERSON => MOVING_PERSON,
        TRUCK => MOVING_TRUCK,
        OTHER_VEHICLE => MOVING_OTHER_VEHICLE,
        other => other,
    }
}

/// Typical HDL-64E remission (0..1) of a material at normal incidence. Calibrated by eye
/// against KITTI's scans: asphalt is dark, vegetation and concrete medium, lane paint and
/// retro-reflective signs bright. Each object instance varies around this.
pub fn base_remission(raw: u16) -> f32 {
    use class::*;
    match raw {
        ROAD => 0.22,
        PARKING => 0.25,
        SIDEWALK => 0.30,
        LANE_MARKING => 0.55,
        BUILDING => 0.32,
        FENCE => 0.30,
        VEGETATION => 0.40,
        TRUNK => 0.33,
        TERRAIN => 0.38,
        POLE => 0.30,
        TRAFFIC_SIGN => 0.85,
        OTHER_OBJECT => 0.25,
        PERSON | MOVING_PERSON => 0.28,
        _ => 0.25, // vehicles: paint varies per instance
    }
}

/// Whether a class is a "thing" with instance ids (SemanticKITTI gives instances to vehicles,
/// people and riders only).
pub fn has_instances(raw: u16) -> bool {
    use class::*;
    matches!(
        raw,
        CAR | BICYCLE | MOTORCYCLE | TRUCK | OTHER_VEHICLE | PERSON | BICYCLIST
    ) || is_moving(raw)
}
