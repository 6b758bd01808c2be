//! The candidate path set of one search (DESIGN.md 5.2-5.3): the junction graph with the start and
//! waypoint cells added, exact "distance until entering waypoint w" tables, the admissible
//! cost-to-go bound, the exact c_min and the budget B = c_min + slack, the region of plots a
//! candidate can measure, and per-edge observation lists.
//!
//! A candidate path starts at the pose, never reverses, ends the moment the last *goal* waypoint
//! is first entered, and costs <= B (`<=`, as the code; loops allowed). Waypoints outside the goal
//! (the later legs of the segmented planner) still turn their first entry into a static reading.
//! A segmented leg's space also carries a *tail*: per heading of the final move, the moves the
//! rest of the batch still needs, which must fit in B too (c_min counts it; a whole batch has
//! none). Owns no scoring (see `score`).

use std::cell::OnceCell;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};

use petgraph::graph::NodeIndex;

use super::{PlanError, checkpoint};
use crate::field::distance::{UNREACHABLE, state_index};
use crate::field::{
    Cell, Field, Heading, JunctionGraph, Pose, StateDistances, distances_from, distances_to_enter,
};
use crate::work::WorkBudget;

/// A cell entered along an edge measures nothing (no plot, or a holdout plot).
pub(crate) const NO_OBS: u32 = u32::MAX;
/// A cell entered along an edge holds a plot outside the scored region (never on a candidate).
pub(crate) const OUT_OF_REGION: u32 = u32::MAX - 1;
const NO_WAYPOINT: u8 = u8::MAX;
/// Goal sizes up to this use the exact subset DP in the lower bound; larger ones the max bound.
const DP_GOAL_LIMIT: usize = 12;

/// One directed run of the per-plan junction graph, with what it measures.
#[derive(Clone, Debug)]
pub(crate) struct EdgeInfo {
    pub heading: Heading,
    pub length: usize,
    pub target: u32,
    /// Local plot ids of the corridor cells entered before the target node (NO_OBS when none).
    pub corridor: Vec<u32>,
    /// Local plot id at the target node.
    pub end: u32,
    /// Waypoint index at the target node, if any.
    pub end_waypoint: u8,
}

impl EdgeInfo {
    pub(crate) fn end_waypoint(&self) -> Option<usize> {
        (self.end_waypoint != NO_WAYPOINT).then_some(self.end_waypoint as usize)
    }
}

/// The per-plan search space.
pub(crate) struct Space<'f> {
    pub field: &'f Field,
    pub graph: JunctionGraph,
    pub start: Pose,
    pub start_node: u32,
    /// Cells of the (not yet visited) batch waypoints; waypoint i is bit i.
    pub waypoints: Vec<Cell>,
    /// Bits that must be visited for a path to be complete.
    pub goal: u64,
    goal_list: Vec<usize>,
    /// Per waypoint, fewest moves from every state whose last one enters it: goal waypoints
    /// only (the others' first entries are static readings, but no bound or region asks how far
    /// they are).
    to_enter: Vec<Option<StateDistances>>,
    /// Fewest moves from the start pose to every state (computed on first use).
    from_start: OnceCell<StateDistances>,
    /// tsp[i * 2^k + mask]: fewest moves to visit every goal waypoint of `mask` (compact goal
    /// bits) right after entering goal waypoint i.
    tsp: Vec<u32>,
    /// Fewest moves of a candidate (plus its tail, see `tail`).
    pub c_min: usize,
    /// B: a candidate's moves plus its tail are at most this.
    pub budget: usize,
    /// Per heading of the move that completes a candidate, the moves that must still fit in the
    /// budget after it ([`UNREACHABLE`]: a candidate may not end so). All 0 for a whole batch; a
    /// segmented leg reserves the rest of its tour this way.
    pub tail: [u32; 4],
    /// The smallest tail.
    min_tail: u32,
    /// Per node, the outgoing edge in each heading (u32::MAX when none).
    pub out: Vec<[u32; 4]>,
    pub edges: Vec<EdgeInfo>,
    /// Waypoint index of each node (NO_WAYPOINT when none).
    node_waypoint: Vec<u8>,
}

impl<'f> Space<'f> {
    #[cfg(test)]
    /// Builds the space; `goal` is a bit mask over `waypoint_plots`. Errors with
    /// [`PlanError::NoPathFound`] when no path visits the goal.
    pub fn new(
        field: &'f Field,
        start: Pose,
        waypoint_plots: &[usize],
        goal: u64,
        slack: usize,
    ) -> Result<Self, PlanError> {
        Self::new_within(
            field,
            start,
            waypoint_plots,
            goal,
            slack,
            &WorkBudget::unlimited(),
        )
    }

    /// [`Space::new`], checking `budget` before every waypoint's distance table.
    pub fn new_within(
        field: &'f Field,
        start: Pose,
        waypoint_plots: &[usize],
        goal: u64,
        slack: usize,
        budget: &WorkBudget,
    ) -> Result<Self, PlanError> {
        Self::with_tail_within(field, start, waypoint_plots, goal, [0; 4], slack, budget)
    }

    /// [`Space::new_within`] whose candidates must leave `tail[h]` moves of the budget when
    /// their last move has heading h; c_min then counts the tail.
    pub fn with_tail_within(
        field: &'f Field,
        start: Pose,
        waypoint_plots: &[usize],
        goal: u64,
        tail: [u32; 4],
        slack: usize,
        budget: &WorkBudget,
    ) -> Result<Self, PlanError> {
        let phase = "building the distance tables";
        checkpoint(budget, phase)?;
        let layout = field.layout();
        if !layout.is_free(start.cell) {
            return Err(PlanError::PoseNotFree { cell: start.cell });
        }
        if waypoint_plots.len() > 64 {
            return Err(PlanError::InvalidRequest {
                reason: "more than 64 waypoints".into(),
            });
        }
        let waypoints: Vec<Cell> = waypoint_plots.iter().map(|&p| field.plot_cell(p)).collect();
        let mut extra = vec![start.cell];
        extra.extend_from_slice(&waypoints);
        let graph = JunctionGraph::build(layout, &extra);
        let start_node = graph
            .node_at(layout, start.cell)
            .expect("start is a node")
            .index() as u32;
        let mut node_waypoint = vec![NO_WAYPOINT; graph.node_count()];
        for (i, &c) in waypoints.iter().enumerate() {
            let n = graph.node_at(layout, c).expect("waypoint is a node");
            node_waypoint[n.index()] = i as u8;
        }
        let goal_list: Vec<usize> = (0..waypoints.len())
            .filter(|i| goal >> i & 1 == 1)
            .collect();
        if goal_list.is_empty() {
            return Err(PlanError::InvalidRequest {
                reason: "a search needs at least one goal waypoint".into(),
            });
        }
        let to_enter: Vec<Option<StateDistances>> = waypoints
            .iter()
            .enumerate()
            .map(|(w, &c)| {
                if goal >> w & 1 == 0 {
                    return Ok(None);
                }
                checkpoint(budget, phase)?;
                Ok(Some(distances_to_enter(layout, c)))
            })
            .collect::<Result<_, PlanError>>()?;
        checkpoint(budget, phase)?;
        let tsp = tsp_table(&goal_list, &waypoints, &to_enter);
        let (out, edges) = edge_table(&graph, &node_waypoint);
        let mut space = Space {
            field,
            graph,
            start,
            start_node,
            waypoints,
            goal,
            goal_list,
            to_enter,
            from_start: OnceCell::new(),
            tsp,
            c_min: 0,
            budget: 0,
            tail,
            min_tail: tail.into_iter().min().unwrap_or(UNREACHABLE),
            out,
            edges,
            node_waypoint,
        };
        let c_min = space
            .shortest_cost()
            .ok_or(PlanError::NoPathFound { candidates: 0 })?;
        space.c_min = c_min;
        space.budget = c_min + slack;
        Ok(space)
    }

    /// Waypoint index at node `n`, if any.
    pub fn waypoint_at_node(&self, n: u32) -> Option<usize> {
        let w = self.node_waypoint[n as usize];
        (w != NO_WAYPOINT).then_some(w as usize)
    }

    fn distances_from_start(&self) -> &StateDistances {
        self.from_start
            .get_or_init(|| distances_from(self.field.layout(), self.start))
    }

    /// Fewest moves from the start pose to (node `n`, heading `h`); [`UNREACHABLE`] when none.
    pub fn moves_from_start(&self, n: u32, h: Heading) -> u32 {
        self.distances_from_start()
            .raw(state_index(self.field.layout(), self.node_cell(n), h))
    }

    /// Fewest moves from (node `n`, heading `h`) whose last one enters waypoint `w` (>= 1);
    /// [`UNREACHABLE`] when none.
    pub fn moves_to_enter(&self, w: usize, n: u32, h: Heading) -> u32 {
        self.enter_raw(w, state_index(self.field.layout(), self.node_cell(n), h))
    }

    /// Fewest moves from state index `s` whose last one enters goal waypoint `w`
    /// ([`UNREACHABLE`] when none, or when `w` is not a goal).
    #[inline]
    fn enter_raw(&self, w: usize, s: usize) -> u32 {
        self.to_enter[w].as_ref().map_or(UNREACHABLE, |t| t.raw(s))
    }

    /// Cell of node `n`.
    pub fn node_cell(&self, n: u32) -> Cell {
        self.graph.node_cell(NodeIndex::new(n as usize))
    }

    /// Waypoint index of the cell, if it is one.
    pub fn waypoint_at_cell(&self, c: Cell) -> Option<usize> {
        self.graph
            .node_at(self.field.layout(), c)
            .and_then(|n| self.waypoint_at_node(n.index() as u32))
    }

    /// Whether a candidate may end with `cost` moves, its last one with `heading`.
    #[inline]
    pub fn ends_within(&self, cost: usize, heading: Heading) -> bool {
        let tail = self.tail[heading.index()];
        tail != UNREACHABLE && cost + tail as usize <= self.budget
    }

    /// Whether a candidate whose last move has heading index `heading` may end with `room`
    /// moves of the budget left.
    #[inline]
    pub fn tail_fits(&self, heading: usize, room: u32) -> bool {
        let tail = self.tail[heading];
        tail != UNREACHABLE && tail <= room
    }

    /// Admissible lower bound on the moves still needed from (cell, heading) when the goal bits
    /// of `visited` are done, the smallest tail included: max of the exact subset bound over BFS
    /// distances and the paper's bounding box (typo fixed: the second line uses the second
    /// coordinate). 0 when done.
    pub fn lower_bound(&self, cell: Cell, heading: Heading, visited: u64) -> u32 {
        let remaining = self.goal & !visited;
        if remaining == 0 {
            return 0;
        }
        if self.min_tail == UNREACHABLE {
            return UNREACHABLE;
        }
        self.lower_bound_to_goals(cell, heading, remaining)
            .saturating_add(self.min_tail)
    }

    /// [`Space::lower_bound`] without the tail, for the goals `remaining` (not empty).
    fn lower_bound_to_goals(&self, cell: Cell, heading: Heading, remaining: u64) -> u32 {
        let s = state_index(self.field.layout(), cell, heading);
        let k = self.goal_list.len();
        let exact = if k <= DP_GOAL_LIMIT {
            let mut compact = 0usize;
            for (ci, &w) in self.goal_list.iter().enumerate() {
                if remaining >> w & 1 == 1 {
                    compact |= 1 << ci;
                }
            }
            let mut best = UNREACHABLE;
            for (ci, &w) in self.goal_list.iter().enumerate() {
                if compact >> ci & 1 == 0 {
                    continue;
                }
                let first = self.enter_raw(w, s);
                let rest = self.tsp[(ci << k) + (compact & !(1 << ci))];
                if first != UNREACHABLE && rest != UNREACHABLE {
                    best = best.min(first + rest);
                }
            }
            best
        } else {
            let mut best = 0;
            for &w in &self.goal_list {
                if remaining >> w & 1 == 1 {
                    best = best.max(self.enter_raw(w, s));
                }
            }
            best
        };
        if exact == UNREACHABLE {
            return UNREACHABLE;
        }
        exact.max(self.bounding_box(cell, remaining))
    }

    /// h(x, W) = (max W1 - min W1) + (max W2 - min W2) + min(max W1 - x1, x1 - min W1)
    ///         + min(max W2 - x2, x2 - min W2), over the box of x and the remaining waypoints.
    pub(crate) fn bounding_box(&self, x: Cell, remaining: u64) -> u32 {
        let (mut r0, mut r1, mut c0, mut c1) = (x.0, x.0, x.1, x.1);
        for (i, &w) in self.waypoints.iter().enumerate() {
            if remaining >> i & 1 == 1 {
                r0 = r0.min(w.0);
                r1 = r1.max(w.0);
                c0 = c0.min(w.1);
                c1 = c1.max(w.1);
            }
        }
        ((r1 - r0) + (c1 - c0) + (r1 - x.0).min(x.0 - r0) + (c1 - x.1).min(x.1 - c0)) as u32
    }

    /// Exact c_min: A* over (node, heading, visited goal bits) with the admissible bound, a
    /// completed path's tail counted.
    fn shortest_cost(&self) -> Option<usize> {
        let key = |n: u32, h: Heading, v: u64| {
            ((v as u128) << 40) | ((n as u128) << 2) | h.index() as u128
        };
        let mut best: HashMap<u128, usize> = HashMap::new();
        let mut heap = BinaryHeap::new();
        let start_lb = self.lower_bound(self.start.cell, self.start.heading, 0);
        if start_lb == UNREACHABLE {
            return None;
        }
        best.insert(key(self.start_node, self.start.heading, 0), 0);
        heap.push(Reverse((
            start_lb as usize,
            0usize,
            self.start_node,
            self.start.heading.index(),
            0u64,
        )));
        while let Some(Reverse((_, g, n, hi, visited))) = heap.pop() {
            let h = Heading::from_index(hi);
            if best.get(&key(n, h, visited)).is_some_and(|&b| b < g) {
                continue;
            }
            if self.goal & !visited == 0 {
                return Some(g);
            }
            for mv in h.allowed_moves() {
                let e = self.out[n as usize][mv.index()];
                if e == u32::MAX {
                    continue;
                }
                let edge = &self.edges[e as usize];
                let mut nv = visited;
                if let Some(w) = edge.end_waypoint() {
                    nv |= 1 << w;
                }
                // A completed path carries its tail as a cost of its final state.
                let (ng, lb) = if self.goal & !nv == 0 {
                    match self.tail[edge.heading.index()] {
                        UNREACHABLE => continue,
                        tail => (g + edge.length + tail as usize, 0),
                    }
                } else {
                    let lb = self.lower_bound(self.node_cell(edge.target), edge.heading, nv);
                    (g + edge.length, lb)
                };
                let k = key(edge.target, edge.heading, nv & self.goal);
                if best.get(&k).is_some_and(|&b| b <= ng) {
                    continue;
                }
                if lb == UNREACHABLE {
                    continue;
                }
                best.insert(k, ng);
                heap.push(Reverse((
                    ng + lb as usize,
                    ng,
                    edge.target,
                    edge.heading.index(),
                    nv & self.goal,
                )));
            }
        }
        None
    }

    /// Plots (non-holdout) that some candidate can enter before its end: cells c with a heading
    /// h such that dist(start -> (c, h)) + min over goal waypoints of dist((c, h) -> w) + the
    /// smallest tail <= B.
    pub fn region_plots(&self, holdout: &[bool]) -> Vec<usize> {
        let layout = self.field.layout();
        let fwd = self.distances_from_start();
        let mut plots = Vec::new();
        for (plot, &cell) in self.field.plot_cells().iter().enumerate() {
            if holdout[plot] {
                continue;
            }
            let reachable = Heading::ALL.iter().any(|&h| {
                let s = state_index(layout, cell, h);
                let there = fwd.raw(s);
                if there == UNREACHABLE {
                    return false;
                }
                self.goal_list.iter().any(|&w| {
                    let on = self.enter_raw(w, s);
                    on != UNREACHABLE
                        && there as usize + on as usize + self.min_tail as usize <= self.budget
                })
            });
            if reachable {
                plots.push(plot);
            }
        }
        plots
    }

    /// Fills every edge's observation lists: `local[plot]` is the plot's id in the scorer
    /// (OUT_OF_REGION if it has none); holdout plots and plot-less cells give NO_OBS.
    pub fn attach_observations(&mut self, local: &[u32], holdout: &[bool]) {
        let field = self.field;
        let map = |c: Cell| match field.plot_at(c) {
            None => NO_OBS,
            Some(p) if holdout[p] => NO_OBS,
            Some(p) => local[p],
        };
        for n in 0..self.graph.node_count() {
            for h in Heading::ALL {
                let e = self.out[n][h.index()];
                if e == u32::MAX {
                    continue;
                }
                let (_, run, _) = self.graph.run(NodeIndex::new(n), h).expect("edge exists");
                let (last, corridor) = run
                    .cells
                    .split_last()
                    .expect("a run enters at least one cell");
                let info = &mut self.edges[e as usize];
                info.corridor = corridor
                    .iter()
                    .map(|&c| map(c))
                    .filter(|&o| o != NO_OBS)
                    .collect();
                info.end = map(*last);
            }
        }
    }

    /// Cells of the path made of `edges` from the start (start included) and its end heading.
    pub fn path_cells(&self, edge_ids: &[u32]) -> (Vec<Cell>, Heading) {
        let mut cells = vec![self.start.cell];
        let mut heading = self.start.heading;
        let mut node = self.start_node as usize;
        for &e in edge_ids {
            let info = &self.edges[e as usize];
            let (_, run, _) = self
                .graph
                .run(NodeIndex::new(node), info.heading)
                .expect("edge exists");
            cells.extend_from_slice(&run.cells);
            heading = info.heading;
            node = info.target as usize;
        }
        (cells, heading)
    }
}

/// Subset DP over the goal waypoints using the cheapest re-entry distances between them.
fn tsp_table(
    goal_list: &[usize],
    waypoints: &[Cell],
    to_enter: &[Option<StateDistances>],
) -> Vec<u32> {
    let k = goal_list.len();
    if k > DP_GOAL_LIMIT {
        return Vec::new();
    }
    // d[i][j]: fewest moves from just having entered goal waypoint i (any heading) to entering j.
    let d: Vec<Vec<u32>> = goal_list
        .iter()
        .map(|&wi| {
            goal_list
                .iter()
                .map(|&wj| {
                    Heading::ALL
                        .iter()
                        .filter_map(|&h| to_enter[wj].as_ref()?.get(waypoints[wi], h))
                        .min()
                        .map_or(UNREACHABLE, |x| x as u32)
                })
                .collect()
        })
        .collect();
    let full = 1usize << k;
    let mut tsp = vec![UNREACHABLE; k * full];
    for i in 0..k {
        tsp[i << k] = 0;
    }
    for mask in 1..full {
        for i in 0..k {
            if mask >> i & 1 == 1 {
                continue;
            }
            let mut best = UNREACHABLE;
            for j in 0..k {
                if mask >> j & 1 == 0 {
                    continue;
                }
                let rest = tsp[(j << k) + (mask & !(1 << j))];
                if d[i][j] != UNREACHABLE && rest != UNREACHABLE {
                    best = best.min(d[i][j] + rest);
                }
            }
            tsp[(i << k) + mask] = best;
        }
    }
    tsp
}

/// The edge ids out of every node (one slot per heading, `u32::MAX` = none) and the edges.
fn edge_table(graph: &JunctionGraph, node_waypoint: &[u8]) -> (Vec<[u32; 4]>, Vec<EdgeInfo>) {
    let mut out = vec![[u32::MAX; 4]; graph.node_count()];
    let mut edges = Vec::with_capacity(graph.edge_count());
    for (n, slots) in out.iter_mut().enumerate() {
        for h in Heading::ALL {
            if let Some((_, run, target)) = graph.run(NodeIndex::new(n), h) {
                slots[h.index()] = edges.len() as u32;
                edges.push(EdgeInfo {
                    heading: run.heading,
                    length: run.length,
                    target: target.index() as u32,
                    corridor: Vec::new(),
                    end: NO_OBS,
                    end_waypoint: node_waypoint[target.index()],
                });
            }
        }
    }
    (out, edges)
}
