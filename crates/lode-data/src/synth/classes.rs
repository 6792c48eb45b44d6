//! The generator's class vocabulary: SemanticKITTI's raw ids, plus a few generator-only ids
//! for things SemanticPOSS tells apart and SemanticKITTI does not (trash cans and cones are
//! both SemanticKITTI's other-object; a bicycle under its rider is part of the bicyclist).
//! [`dataset_label`] turns a generator id into the raw id of the dataset being written.

use crate::labelmap::DatasetKind;

/// The generator's class ids: SemanticKITTI's raw ids (the values a SemanticKITTI `.label`
/// file gets) and the generator-only ids at 1001 and above.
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

    // Generator-only ids (never written: see `dataset_label`).
    /// A trash can (SemanticKITTI: other-object; SemanticPOSS: trashcan).
    pub const TRASH_CAN: u16 = 1001;
    /// A traffic cone or a stone (SemanticKITTI: other-object; SemanticPOSS: cone/stone).
    pub const CONE: u16 = 1002;
    /// A person standing in a group (SemanticKITTI: person; SemanticPOSS: 2+ person).
    pub const PERSON_GROUP: u16 = 1003;
    /// The bicycle of a moving cyclist (SemanticKITTI: moving-bicyclist, with its rider;
    /// SemanticPOSS: bike, the rider being "rider").
    pub const RIDDEN_BICYCLE: u16 = 1004;
}

/// SemanticPOSS's raw class ids (its `labels/*.label` values).
pub mod poss {
    /// unlabeled
    pub const UNLABELED: u16 = 0;
    /// 1 person
    pub const PERSON: u16 = 4;
    /// 2+ person (people walking or standing together)
    pub const PERSONS: u16 = 5;
    /// rider (of a bike)
    pub const RIDER: u16 = 6;
    /// car
    pub const CAR: u16 = 7;
    /// trunk
    pub const TRUNK: u16 = 8;
    /// plants (foliage, bushes, hedges, grass)
    pub const PLANTS: u16 = 9;
    /// traffic sign 1 (standing)
    pub const TRAFFIC_SIGN: u16 = 10;
    /// pole
    pub const POLE: u16 = 13;
    /// trashcan
    pub const TRASHCAN: u16 = 14;
    /// building
    pub const BUILDING: u16 = 15;
    /// cone/stone
    pub const CONE_STONE: u16 = 16;
    /// fence
    pub const FENCE: u16 = 17;
    /// bike (bicycles and motorbikes, parked or ridden)
    pub const BIKE: u16 = 21;
    /// ground (road, sidewalk, terrain)
    pub const GROUND: u16 = 22;
}

/// The raw label the dataset `kind` gives a generator class id. SemanticKITTI keeps its own
/// ids (the generator-only ones become the class SemanticKITTI files them under);
/// SemanticPOSS has no moving classes, one ground class (road, parking, sidewalk, lane
/// markings and terrain) and one bike class (bicycles and motorcycles), and files
/// other-object as unlabeled (its classes have no such bucket).
pub fn dataset_label(kind: DatasetKind, raw: u16) -> u16 {
    use class::*;
    match kind {
        DatasetKind::SemanticKitti => match raw {
            TRASH_CAN | CONE => OTHER_OBJECT,
            PERSON_GROUP => PERSON,
            RIDDEN_BICYCLE => MOVING_BICYCLIST,
            other => other,
        },
        DatasetKind::SemanticPoss => match raw {
            CAR | TRUCK | OTHER_VEHICLE | MOVING_CAR | MOVING_TRUCK | MOVING_OTHER_VEHICLE => poss::CAR,
            BICYCLE | MOTORCYCLE | RIDDEN_BICYCLE => poss::BIKE,
            PERSON | MOVING_PERSON => poss::PERSON,
            PERSON_GROUP => poss::PERSONS,
            BICYCLIST | MOVING_BICYCLIST => poss::RIDER,
            ROAD | PARKING | SIDEWALK | LANE_MARKING | TERRAIN => poss::GROUND,
            BUILDING => poss::BUILDING,
            FENCE => poss::FENCE,
            VEGETATION => poss::PLANTS,
            TRUNK => poss::TRUNK,
            POLE => poss::POLE,
            TRAFFIC_SIGN => poss::TRAFFIC_SIGN,
            TRASH_CAN => poss::TRASHCAN,
            CONE => poss::CONE_STONE,
            _ => poss::UNLABELED,
        },
    }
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

/// The SemanticKITTI id whose colour [`super::class_colour`] gives a raw label of `kind`
/// (the pictures use SemanticKITTI's palette): SemanticPOSS ids go to the SemanticKITTI
/// class of the same meaning.
pub fn palette_id(kind: DatasetKind, raw: u16) -> u16 {
    use class::*;
    match kind {
        DatasetKind::SemanticKitti => raw,
        DatasetKind::SemanticPoss => match raw {
            0 => 0,
            poss::PERSON | poss::PERSONS => PERSON,
            poss::RIDER => BICYCLIST,
            poss::CAR => CAR,
            poss::TRUNK => TRUNK,
            poss::PLANTS => VEGETATION,
            10..=12 => TRAFFIC_SIGN,
            poss::POLE => POLE,
            poss::BUILDING => BUILDING,
            poss::FENCE => FENCE,
            poss::BIKE => BICYCLE,
            poss::GROUND => SIDEWALK,
            _ => OTHER_OBJECT,
        },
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
        PERSON | MOVING_PERSON | PERSON_GROUP => 0.28,
        TRASH_CAN => 0.25,
        // Cones carry retro-reflective bands.
        CONE => 0.6,
        _ => 0.25, // vehicles: paint varies per instance
    }
}

/// Whether a class is a "thing" with instance ids (SemanticKITTI gives instances to vehicles,
/// people and riders only).
pub fn has_instances(raw: u16) -> bool {
    use class::*;
    matches!(
        raw,
        CAR | BICYCLE | MOTORCYCLE | TRUCK | OTHER_VEHICLE | PERSON | BICYCLIST | PERSON_GROUP
    ) || is_moving(raw)
}
