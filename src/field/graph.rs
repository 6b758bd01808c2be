//! The compressed junction graph (petgraph) that every path search walks instead of cells.
//!
//! Nodes are the free cells where the robot can do more than go straight (junctions, turns, dead
//! ends, isolated cells) plus any extra cells the caller needs (start cell, waypoints). Every other
//! free cell is a straight corridor cell: its only free neighbours are the two opposite ones, so
//! under the no-reversal rule a robot inside it can only continue forward. A directed edge is the
//! straight run from a node, leaving in one heading, through corridor cells to the next node;
//! the robot arrives with the same heading. Hence a sequence of edges whose consecutive headings
//! never reverse is exactly a no-reversal cell path between nodes, and vice versa (the tests check
//! this both ways on random grids).

use petgraph::graph::{DiGraph, EdgeIndex, NodeIndex};

use super::{Cell, FieldLayout, Heading, pose::step};

/// A node of the junction graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JunctionNode {
    /// The free cell the node sits on (at most one node per cell).
    pub cell: Cell,
}

/// A straight run between two nodes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Run {
    /// Direction of travel (leaving and arriving).
    pub heading: Heading,
    /// Number of moves (= `cells.len()`).
    pub length: usize,
    /// The cells entered, in order; the last one is the target node's cell.
    pub cells: Vec<Cell>,
}

const NO_NODE: u32 = u32::MAX;

/// Junction graph of one layout (plus extra nodes).
#[derive(Clone, Debug)]
pub struct JunctionGraph {
    graph: DiGraph<JunctionNode, Run>,
    node_of_cell: Vec<u32>,
    out: Vec<[Option<EdgeIndex>; 4]>,
}

/// True when a free cell is a straight corridor cell: exactly two free neighbours, opposite.
pub fn is_corridor_cell(layout: &FieldLayout, cell: Cell) -> bool {
    let (h, w) = (layout.height(), layout.width());
    let free = |d: Heading| step(cell, d, h, w).is_some_and(|c| layout.is_free(c));
    let (n, e, s, wst) = (
        free(Heading::N),
        free(Heading::E),
        free(Heading::S),
        free(Heading::W),
    );
    (n && s && !e && !wst) || (e && wst && !n && !s)
}

impl JunctionGraph {
    /// Builds the graph; `extra` cells (start, waypoints) become nodes too. Blocked or
    /// out-of-grid extra cells are ignored (callers validate poses first).
    pub fn build(layout: &FieldLayout, extra: &[Cell]) -> Self {
        let (h, w) = (layout.height(), layout.width());
        let mut graph = DiGraph::new();
        let mut node_of_cell = vec![NO_NODE; h * w];
        for r in 0..h {
            for c in 0..w {
                if layout.is_free((r, c)) && !is_corridor_cell(layout, (r, c)) {
                    node_of_cell[r * w + c] =
                        graph.add_node(JunctionNode { cell: (r, c) }).index() as u32;
                }
            }
        }
        for &cell in extra {
            if layout.is_free(cell) && node_of_cell[layout.cell_index(cell)] == NO_NODE {
                node_of_cell[layout.cell_index(cell)] =
                    graph.add_node(JunctionNode { cell }).index() as u32;
            }
        }
        let mut out = vec![[None; 4]; graph.node_count()];
        for u in 0..graph.node_count() {
            let start = graph[NodeIndex::new(u)].cell;
            for heading in Heading::ALL {
                let mut cells = Vec::new();
                let mut cur = start;
                let target = loop {
                    match step(cur, heading, h, w) {
                        Some(next) if layout.is_free(next) => {
                            cells.push(next);
                            cur = next;
                            let id = node_of_cell[layout.cell_index(next)];
                            if id != NO_NODE {
                                break Some(id);
                            }
                        }
                        _ => break None,
                    }
                };
                // A run always ends at a node: corridor cells continue straight (module doc).
                if let Some(v) = target {
                    let length = cells.len();
                    let e = graph.add_edge(
                        NodeIndex::new(u),
                        NodeIndex::new(v as usize),
                        Run {
                            heading,
                            length,
                            cells,
                        },
                    );
                    out[u][heading.index()] = Some(e);
                }
            }
        }
        JunctionGraph {
            graph,
            node_of_cell,
            out,
        }
    }

    /// The petgraph graph (node weights: cells; edge weights: runs).
    pub fn graph(&self) -> &DiGraph<JunctionNode, Run> {
        &self.graph
    }

    /// Number of nodes; node indices are `0..node_count()`.
    pub fn node_count(&self) -> usize {
        self.graph.node_count()
    }

    /// Number of directed runs (at most four per node, one per leaving heading).
    pub fn edge_count(&self) -> usize {
        self.graph.edge_count()
    }

    /// The node sitting on `cell`, if any. `cell` must be inside the grid of the layout.
    pub fn node_at(&self, layout: &FieldLayout, cell: Cell) -> Option<NodeIndex> {
        if !layout.contains(cell) {
            return None;
        }
        let id = self.node_of_cell[layout.cell_index(cell)];
        (id != NO_NODE).then(|| NodeIndex::new(id as usize))
    }

    /// The cell of node `n`. Panics if `n` is not a node of this graph.
    pub fn node_cell(&self, n: NodeIndex) -> Cell {
        self.graph[n].cell
    }

    /// The run leaving `n` in `heading`, with its target node.
    pub fn run(&self, n: NodeIndex, heading: Heading) -> Option<(EdgeIndex, &Run, NodeIndex)> {
        let e = self.out[n.index()][heading.index()]?;
        let (_, target) = self.graph.edge_endpoints(e)?;
        Some((e, &self.graph[e], target))
    }

    /// The runs a robot at node `n` facing `heading` may take (no reversal), in N, E, S, W order.
    pub fn allowed_runs(
        &self,
        n: NodeIndex,
        heading: Heading,
    ) -> impl Iterator<Item = (EdgeIndex, &Run, NodeIndex)> + '_ {
        heading.allowed_moves().filter_map(move |h| self.run(n, h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::{
        LayoutSpec, Pose, RowsRangesSpec,
        distance::{distances_from, state_index},
    };
    use proptest::prelude::*;
    use std::cmp::Reverse;
    use std::collections::{BTreeSet, BinaryHeap};

    fn layout_from(free: &[bool], h: usize, w: usize) -> Option<FieldLayout> {
        let rows = (0..h)
            .map(|r| {
                (0..w)
                    .map(|c| if free[r * w + c] { '.' } else { '#' })
                    .collect()
            })
            .collect();
        FieldLayout::from_spec(&LayoutSpec::Grid(rows)).ok()
    }

    /// Every no-reversal cell path from `start` of at most `budget` moves, as cell sequences.
    fn cell_paths(l: &FieldLayout, start: Pose, budget: usize) -> BTreeSet<Vec<Cell>> {
        fn rec(
            l: &FieldLayout,
            cell: Cell,
            h: Heading,
            left: usize,
            path: &mut Vec<Cell>,
            out: &mut BTreeSet<Vec<Cell>>,
        ) {
            out.insert(path.clone());
            if left == 0 {
                return;
            }
            for nh in h.allowed_moves() {
                if let Some(n) = step(cell, nh, l.height(), l.width()).filter(|&c| l.is_free(c)) {
                    path.push(n);
                    rec(l, n, nh, left - 1, path, out);
                    path.pop();
                }
            }
        }
        let mut out = BTreeSet::new();
        rec(
            l,
            start.cell,
            start.heading,
            budget,
            &mut vec![start.cell],
            &mut out,
        );
        out
    }

    /// The same over the junction graph, keeping only paths that end on a node.
    fn graph_paths(
        l: &FieldLayout,
        g: &JunctionGraph,
        start: Pose,
        budget: usize,
    ) -> BTreeSet<Vec<Cell>> {
        fn rec(
            g: &JunctionGraph,
            n: NodeIndex,
            h: Heading,
            left: usize,
            path: &mut Vec<Cell>,
            out: &mut BTreeSet<Vec<Cell>>,
        ) {
            out.insert(path.clone());
            for (_, run, target) in g.allowed_runs(n, h) {
                if run.length > left {
                    continue;
                }
                let len = path.len();
                path.extend_from_slice(&run.cells);
                rec(g, target, run.heading, left - run.length, path, out);
                path.truncate(len);
            }
        }
        let mut out = BTreeSet::new();
        let n = g.node_at(l, start.cell).unwrap();
        rec(g, n, start.heading, budget, &mut vec![start.cell], &mut out);
        out
    }

    fn grid_case() -> impl Strategy<Value = (usize, usize, Vec<bool>, usize, usize, usize, usize)> {
        (2usize..6, 2usize..6).prop_flat_map(|(h, w)| {
            (
                Just(h),
                Just(w),
                proptest::collection::vec(proptest::bool::weighted(0.75), h * w),
                0..h,
                0..w,
                0usize..4,
                0usize..9,
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn junction_graph_paths_equal_cell_paths((h, w, free, r, c, hd, budget) in grid_case()) {
            let mut free = free;
            free[r * w + c] = true;
            let Some(l) = layout_from(&free, h, w) else { return Ok(()) };
            let start = Pose::new((r, c), Heading::from_index(hd));
            let g = JunctionGraph::build(&l, &[start.cell]);
            let on_node = |p: &Vec<Cell>| g.node_at(&l, *p.last().unwrap()).is_some();
            let cells: BTreeSet<Vec<Cell>> = cell_paths(&l, start, budget).into_iter().filter(on_node).collect();
            let graph = graph_paths(&l, &g, start, budget);
            prop_assert_eq!(cells, graph);
        }

        #[test]
        fn junction_graph_distances_equal_cell_bfs((h, w, free, r, c, hd, _b) in grid_case()) {
            let mut free = free;
            free[r * w + c] = true;
            let Some(l) = layout_from(&free, h, w) else { return Ok(()) };
            let start = Pose::new((r, c), Heading::from_index(hd));
            let g = JunctionGraph::build(&l, &[start.cell]);
            let bfs = distances_from(&l, start);
            // Dijkstra over (node, heading).
            let mut best = vec![usize::MAX; g.node_count() * 4];
            let s = g.node_at(&l, start.cell).unwrap();
            let mut heap = BinaryHeap::new();
            best[s.index() * 4 + start.heading.index()] = 0;
            heap.push(Reverse((0usize, s.index(), start.heading.index())));
            while let Some(Reverse((d, n, hi))) = heap.pop() {
                if d > best[n * 4 + hi] { continue; }
                for (_, run, t) in g.allowed_runs(NodeIndex::new(n), Heading::from_index(hi)) {
                    let nd = d + run.length;
                    let k = t.index() * 4 + run.heading.index();
                    if nd < best[k] { best[k] = nd; heap.push(Reverse((nd, t.index(), run.heading.index()))); }
                }
            }
            for n in 0..g.node_count() {
                let cell = g.node_cell(NodeIndex::new(n));
                for hh in Heading::ALL {
                    let want = bfs.raw(state_index(&l, cell, hh));
                    let got = best[n * 4 + hh.index()];
                    let want = if want == crate::field::distance::UNREACHABLE { usize::MAX } else { want as usize };
                    prop_assert_eq!(got, want, "node {:?} heading {:?}", cell, hh);
                }
            }
        }
    }

    #[test]
    fn paper_field_graph_is_small() {
        let l = FieldLayout::from_spec(&LayoutSpec::RowsRanges(RowsRangesSpec {
            plot_columns: 15,
            ranges: 25,
            alley_every: Some(5),
            alleys_after: None,
        }))
        .unwrap();
        let g = JunctionGraph::build(&l, &[]);
        // Nodes: the 15 plot columns on each of the 6 alley rows; alley cells between them are
        // east-west corridor cells, plot cells between alleys north-south corridor cells.
        assert_eq!(g.node_count(), 90);
        assert!(is_corridor_cell(&l, (3, 0)));
        assert!(is_corridor_cell(&l, (6, 1)));
        assert!(!is_corridor_cell(&l, (6, 2)));
        let top_left = g.node_at(&l, (0, 0)).unwrap();
        let (_, run, t) = g.run(top_left, Heading::S).unwrap();
        assert_eq!(run.length, 6);
        assert_eq!(g.node_cell(t), (6, 0));
        assert!(g.run(top_left, Heading::N).is_none());
    }
}
