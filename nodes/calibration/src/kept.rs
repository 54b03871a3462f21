//! The spots a station keeps for sensors that appear later: compact (the ids a station holds
//! once), in [`SpotKey`] order.

use geomag_messages::AbsoluteSpot;
use std::collections::{BTreeMap, VecDeque};

/// Spots are ordered by time, then by their values, so that two different spots at one instant
/// are processed in an order that does not depend on arrival.
pub(crate) type SpotKey = (i64, [u64; 3]);

pub(crate) fn spot_key(spot: &AbsoluteSpot) -> SpotKey {
    (spot.t_ns, spot.xyz.map(f64::to_bits))
}

/// A spot as its station keeps it: the message without the ids the station already holds.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct KeptSpot {
    t_ns: i64,
    xyz: [f64; 3],
    f: f64,
    d_deg: f64,
    i_deg: f64,
    sigma: Option<[f64; 3]>,
    variometer: Option<[f64; 3]>,
    /// Index of the spot's (instrument, pier) in [`KeptSpots::sources`].
    source: usize,
}

/// The spots a station keeps for sensors that appear later (the last window's worth), in
/// [`SpotKey`] order. Compact: a full 4-day window is a few hundred spots per station, and a
/// node serves many stations.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct KeptSpots {
    spots: VecDeque<KeptSpot>,
    /// The distinct (instrument, pier) of the kept spots.
    sources: Vec<(String, String)>,
}

impl KeptSpots {
    fn key(spot: &KeptSpot) -> SpotKey {
        (spot.t_ns, spot.xyz.map(f64::to_bits))
    }

    /// Where `key` is, or would be inserted.
    fn position(&self, key: &SpotKey) -> Result<usize, usize> {
        self.spots.binary_search_by(|s| KeptSpots::key(s).cmp(key))
    }

    pub(crate) fn contains(&self, key: &SpotKey) -> bool {
        self.position(key).is_ok()
    }

    pub(crate) fn insert(&mut self, spot: &AbsoluteSpot) {
        let key = spot_key(spot);
        let Err(at) = self.position(&key) else {
            return;
        };
        let source = (spot.instrument.as_str(), spot.pier.as_str());
        let source = match self
            .sources
            .iter()
            .position(|(i, p)| (i.as_str(), p.as_str()) == source)
        {
            Some(k) => k,
            None => {
                self.sources
                    .push((spot.instrument.clone(), spot.pier.clone()));
                self.sources.len() - 1
            }
        };
        self.spots.insert(
            at,
            KeptSpot {
                t_ns: spot.t_ns,
                xyz: spot.xyz,
                f: spot.f,
                d_deg: spot.d_deg,
                i_deg: spot.i_deg,
                sigma: spot.sigma,
                variometer: spot.variometer,
                source,
            },
        );
    }

    /// Drops the spots at or before `horizon`.
    pub(crate) fn drop_until(&mut self, horizon: i64) {
        while self.spots.front().is_some_and(|s| s.t_ns <= horizon) {
            self.spots.pop_front();
        }
    }

    pub(crate) fn newest_ns(&self) -> Option<i64> {
        self.spots.back().map(|s| s.t_ns)
    }

    /// The kept spots as messages of `station`, by key.
    pub(crate) fn to_messages(&self, station: &str) -> BTreeMap<SpotKey, AbsoluteSpot> {
        self.spots
            .iter()
            .map(|s| {
                let (instrument, pier) = &self.sources[s.source];
                let spot = AbsoluteSpot {
                    station: station.to_string(),
                    instrument: instrument.clone(),
                    pier: pier.clone(),
                    t_ns: s.t_ns,
                    xyz: s.xyz,
                    f: s.f,
                    d_deg: s.d_deg,
                    i_deg: s.i_deg,
                    sigma: s.sigma,
                    variometer: s.variometer,
                };
                (KeptSpots::key(s), spot)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_messages::time::NANOS_PER_SECOND;

    fn spot(t_s: i64, instrument: &str, pier: &str, x: f64) -> AbsoluteSpot {
        let mut spot = AbsoluteSpot::new("DOU", instrument, t_s * NANOS_PER_SECOND, [x, 1.0, 2.0]);
        spot.pier = pier.to_string();
        // Finite throughout, so that the messages compare equal.
        (spot.f, spot.d_deg, spot.i_deg) = (3.0, -1.5, 65.0);
        spot.sigma = Some([0.1, 0.2, 0.3]);
        spot
    }

    #[test]
    fn kept_spots_give_back_the_messages_in_key_order_once_each() {
        let spots = [
            spot(30, "autodif", "A", 1.0),
            spot(10, "diflux", "B", 2.0),
            spot(20, "autodif", "A", 3.0),
            spot(20, "autodif", "A", 0.5),
            spot(40, "diflux", "", 4.0),
        ];
        let mut kept = KeptSpots::default();
        for s in &spots {
            kept.insert(s);
        }
        kept.insert(&spots[0]);
        assert!(kept.contains(&spot_key(&spots[1])));
        assert_eq!(kept.sources.len(), 3, "(instrument, pier) kept once each");
        let mut expected: Vec<AbsoluteSpot> = spots.to_vec();
        expected.sort_by_key(spot_key);
        let back: Vec<AbsoluteSpot> = kept.to_messages("DOU").into_values().collect();
        assert_eq!(back, expected);

        kept.drop_until(20 * NANOS_PER_SECOND);
        let times: Vec<i64> = kept
            .spots
            .iter()
            .map(|s| s.t_ns / NANOS_PER_SECOND)
            .collect();
        assert_eq!(times, [30, 40]);
        assert_eq!(kept.newest_ns(), Some(40 * NANOS_PER_SECOND));
        assert!(!kept.contains(&spot_key(&spots[1])));
    }
}
