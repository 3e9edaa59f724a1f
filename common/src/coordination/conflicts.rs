//! Where two lanes conflict: the pairs of grid points (one on each lane) at which the two
//! footprints come closer than the clearance (widened by half of each lane's sweep between grid
//! points, so that any pair of positions in between that is too close rounds to a recorded
//! pair), and the boxes covering them that the search works with.

use super::Lane;
use rustc_hash::FxHashMap as HashMap;

/// Length (in grid cells of the robot being planned) of the slices its conflict boxes are cut
/// into: a box stands for "robot a within these points while robot b is within those".
pub const SLICE_CELLS: u32 = 4;

/// Grid points per block of the broad phase.
pub const BLOCK_POINTS: usize = 4;

/// For every pair of lanes (lower index first), the conflicting grid point pairs
/// (point on the lower-indexed lane, point on the other).
#[derive(Debug, Default)]
pub struct Conflicts {
    pairs: HashMap<(u32, u32), Vec<(u32, u32)>>,
    /// For every lane, the lanes it conflicts with.
    neighbours: Vec<Vec<u32>>,
}

/// A box in the coordination diagram of robot `own` against robot `other`: both within these
/// grid ranges (inclusive, in whole points; a point stands for ± half a cell) means too close.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConflictBox {
    /// The other robot (index of its lane).
    pub other: u32,
    /// Grid points of the robot being planned.
    pub own: (u32, u32),
    /// Grid points of the other robot.
    pub theirs: (u32, u32),
}

impl Conflicts {
    /// The conflicts of every pair of `lanes` at `clearance` (m).
    ///
    /// Broad phase on blocks of [`BLOCK_POINTS`] grid points (a circle around each block's
    /// middle point), then every pair of points of two blocks that may conflict: by centre
    /// distance against the footprints' outer and inner circles, and the exact gap between.
    pub fn of(lanes: &[Lane], clearance: f64) -> Conflicts {
        let r_max = lanes.iter().map(|l| l.footprint().radius()).fold(0.0, f64::max);
        let sweep_max = lanes.iter().map(Lane::sweep).fold(0.0, f64::max);
        // Blocks: (lane, first point, last point, centre x, centre y, radius).
        let mut blocks: Vec<(u32, u32, u32, f64, f64, f64)> = Vec::new();
        for (i, lane) in lanes.iter().enumerate() {
            let last = lane.last();
            let mut k0 = 0;
            while k0 <= last {
                let k1 = (k0 + BLOCK_POINTS - 1).min(last);
                let c = lane.pose_at_point((k0 + k1) / 2);
                let radius = (k0..=k1)
                    .map(|k| {
                        let p = lane.pose_at_point(k);
                        (p.x - c.x).hypot(p.y - c.y)
                    })
                    .fold(0.0, f64::max);
                blocks.push((i as u32, k0 as u32, k1 as u32, c.x, c.y, radius));
                k0 = k1 + 1;
            }
        }
        let block_max = blocks.iter().map(|b| b.5).fold(0.0, f64::max);
        let cell = (2.0 * r_max + clearance + sweep_max + 2.0 * block_max + 1e-9).max(1e-3);
        let key = |x: f64, y: f64| ((x / cell).floor() as i64, (y / cell).floor() as i64);
        let mut grid: HashMap<(i64, i64), Vec<u32>> = HashMap::default();
        for (n, b) in blocks.iter().enumerate() {
            grid.entry(key(b.3, b.4)).or_default().push(n as u32);
        }
        let mut pairs: HashMap<(u32, u32), Vec<(u32, u32)>> = HashMap::default();
        let mut test = |x: u32, y: u32| {
            let (a, b) = (blocks[x as usize], blocks[y as usize]);
            if a.0 == b.0 {
                return;
            }
            let (a, b) = if a.0 < b.0 { (a, b) } else { (b, a) };
            let (la, lb) = (&lanes[a.0 as usize], &lanes[b.0 as usize]);
            let (fa, fb) = (la.footprint(), lb.footprint());
            let within = clearance + 0.5 * (la.sweep() + lb.sweep());
            let outer = within + fa.radius() + fb.radius();
            let (dx, dy) = (a.3 - b.3, a.4 - b.4);
            let block_reach = outer + a.5 + b.5;
            if dx * dx + dy * dy >= block_reach * block_reach {
                return;
            }
            let inner = within + fa.inner() + fb.inner();
            let has_inner = fa.inner() + fb.inner() > 0.0;
            let cells = pairs.entry((a.0, b.0)).or_default();
            for ka in a.1..=a.2 {
                let pa = la.pose_at_point(ka as usize);
                for kb in b.1..=b.2 {
                    let pb = lb.pose_at_point(kb as usize);
                    let d2 = (pa.x - pb.x) * (pa.x - pb.x) + (pa.y - pb.y) * (pa.y - pb.y);
                    if d2 >= outer * outer {
                        continue;
                    }
                    if la.in_contact(ka as f64, lb, kb as f64) {
                        continue;
                    }
                    if (has_inner && d2 < inner * inner) || fa.at(pa).within(&fb.at(pb), within) {
                        cells.push((ka, kb));
                    }
                }
            }
        };
        for (&(cx, cy), here) in &grid {
            // Each pair of buckets once: this one with itself and with four of its neighbours.
            for (n, &a) in here.iter().enumerate() {
                for &b in &here[n + 1..] {
                    test(a, b);
                }
            }
            for (dx, dy) in [(1, 0), (1, 1), (0, 1), (-1, 1)] {
                let Some(there) = grid.get(&(cx + dx, cy + dy)) else { continue };
                for &a in here {
                    for &b in there {
                        test(a, b);
                    }
                }
            }
        }
        pairs.retain(|_, cells| !cells.is_empty());
        let mut neighbours = vec![Vec::new(); lanes.len()];
        for &(a, b) in pairs.keys() {
            neighbours[a as usize].push(b);
            neighbours[b as usize].push(a);
        }
        for list in &mut neighbours {
            list.sort_unstable();
        }
        Conflicts { pairs, neighbours }
    }

    /// Which lane has to be planned before which: where a robot's start is in another's way,
    /// it must have left before the other passes (it goes first); where its end is in another's
    /// way, the other must have passed before it arrives there (it goes after). Pairs
    /// (earlier, later).
    pub fn precedences(&self, lanes: &[Lane]) -> Vec<(u32, u32)> {
        let mut out = Vec::new();
        for (&(a, b), cells) in &self.pairs {
            let (last_a, last_b) = (lanes[a as usize].last() as u32, lanes[b as usize].last() as u32);
            let (mut a_start, mut a_end, mut b_start, mut b_end) = (false, false, false, false);
            for &(ca, cb) in cells {
                // Only where the other robot is under way: two starts or two ends too close
                // are refused before.
                let (a_moving, b_moving) = (ca != 0 && ca != last_a, cb != 0 && cb != last_b);
                a_start |= ca == 0 && b_moving;
                a_end |= ca == last_a && b_moving;
                b_start |= cb == 0 && a_moving;
                b_end |= cb == last_b && a_moving;
            }
            if a_start || b_end {
                out.push((a, b));
            }
            if b_start || a_end {
                out.push((b, a));
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// The lanes that conflict with lane `lane` somewhere.
    pub fn neighbours(&self, lane: usize) -> &[u32] {
        self.neighbours.get(lane).map_or(&[][..], Vec::as_slice)
    }

    /// The boxes of lane `own` against lane `other`, cut into slices of [`SLICE_CELLS`] of
    /// `own`'s grid, appended to `out` (in no particular order: the search sorts them).
    pub fn boxes(&self, own: usize, other: usize, out: &mut Vec<ConflictBox>) {
        let (key, flip) =
            if own < other { ((own as u32, other as u32), false) } else { ((other as u32, own as u32), true) };
        let Some(cells) = self.pairs.get(&key) else { return };
        let mut slices: HashMap<u32, ConflictBox> = HashMap::default();
        for &(a, b) in cells {
            let (mine, theirs) = if flip { (b, a) } else { (a, b) };
            let entry = slices.entry(mine / SLICE_CELLS).or_insert(ConflictBox {
                other: other as u32,
                own: (mine, mine),
                theirs: (theirs, theirs),
            });
            entry.own = (entry.own.0.min(mine), entry.own.1.max(mine));
            entry.theirs = (entry.theirs.0.min(theirs), entry.theirs.1.max(theirs));
        }
        out.extend(slices.into_values());
    }
}
