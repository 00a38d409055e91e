//! obvhs' binary BVH collapsed into eight-wide [`Node`]s: the cost-optimal collapse of Ylitie,
//! Karras and Laine (2017) with obvhs' child order, as its `bvh2_to_cwbvh` runs them, giving
//! with obvhs' leaves (`Leaves::OBVHS`, for the test) the same tree, node numbering and leaf slots
//! (`the_collapse_is_obvhs_own`), but forked over subtrees and written straight into our nodes.
//! The tracer's leaves are larger ([`Leaves::TRACER`]). obvhs' runs on one thread, through its
//! quantized nodes, and was most of a build (Littlest Tokyo: 46–48 of 67 ms).
//!
//! Three passes over the binary tree, each forked [`FORK_DEPTH`] levels down: the collapse's
//! costs bottom-up ([`Collapse::cost`]), the size of each wide node's subtree
//! ([`Collapse::count`]), and the wide nodes top-down into the slices those sizes split off
//! ([`Collapse::emit`]); then one over the wide nodes in parallel for their leaf slots
//! ([`Collapse::lay_out_leaves`]). Which subtrees fork depends on the tree alone, and each pass's
//! result on its inputs alone, so the BVH is the same whatever the thread count.

use super::{Node, LANES};
use glam::Vec3A;
use obvhs::bvh2::Bvh2;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};

/// Binary-tree levels below which a pass's two subtrees run as separate tasks.
const FORK_DEPTH: u32 = 10;

/// The leaves a collapse makes: at most `max` triangles, each costing `cost` against 1 for a
/// node (obvhs' `PRIM_COST`).
#[derive(Clone, Copy, Debug)]
pub(super) struct Leaves {
    pub(super) max: u32,
    pub(super) cost: f32,
}

impl Leaves {
    /// obvhs' own: up to three triangles (its CWBVH has three bits for a leaf's count), each at
    /// 0.3 of a node.
    #[cfg(test)]
    pub(super) const OBVHS: Leaves = Leaves { max: 3, cost: 0.3 };

    /// The tracer's: up to eight triangles at 0.1 of a node. The leaves hold about twice as many
    /// triangles, and the nodes number half (pandora 6296 → 2902, about Embree's 3776): the walk
    /// waits on each node's load, and a smaller tree stays in the nearer caches.
    pub(super) const TRACER: Leaves = Leaves { max: 8, cost: 0.1 };

    /// These leaves with at most `max` triangles (a preset's `max_prims_per_leaf`), and at least 1.
    pub(super) fn capped(self, max: u32) -> Leaves {
        Leaves { max: max.clamp(1, self.max), ..self }
    }
}

/// A binary node's decisions: the best way to hold its subtree in at most `i + 1` children,
/// for `i` below this.
const WAYS: usize = 7;

/// What a binary node becomes when its parent's wide node takes it with at most `i + 1`
/// children.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Kind {
    /// A leaf child: its triangles, at most three.
    Leaf,
    /// An inner child: a wide node of its own.
    Inner,
    /// Its children spread over the parent's slots: `left` slots' worth for its first child's
    /// decision, `right` for its second's.
    Distribute,
}

#[derive(Clone, Copy, Debug)]
struct Decision {
    cost: f32,
    kind: Kind,
    left: u8,
    right: u8,
}

impl Decision {
    /// One word, so that the forked cost pass can keep the table in atomics.
    fn pack(self) -> u64 {
        let kind = match self.kind {
            Kind::Leaf => 0u64,
            Kind::Inner => 1,
            Kind::Distribute => 2,
        };
        u64::from(self.cost.to_bits()) | kind << 32 | u64::from(self.left) << 40 | u64::from(self.right) << 48
    }

    fn unpack(word: u64) -> Decision {
        let kind = match (word >> 32) & 0xff {
            0 => Kind::Leaf,
            1 => Kind::Inner,
            _ => Kind::Distribute,
        };
        Decision { cost: f32::from_bits(word as u32), kind, left: (word >> 40) as u8, right: (word >> 48) as u8 }
    }
}

/// No slot count: a decision that distributes nothing.
const NONE: u8 = u8::MAX;

/// The wide nodes of `bvh2` with `leaves` (of at most 8 triangles), and the leaf slots:
/// each node's triangles from a multiple of [`LANES`], in node order, as indices into the
/// triangles `bvh2` was built over (`u32::MAX` in the slots that pad a node's range).
pub(super) fn collapse(bvh2: &Bvh2, leaves: Leaves) -> (Vec<Node>, Vec<u32>) {
    if bvh2.nodes.is_empty() {
        return (Vec::new(), Vec::new());
    }
    let collapse = Collapse {
        bvh2,
        leaves,
        decisions: std::iter::repeat_with(|| AtomicU64::new(0)).take(bvh2.nodes.len() * WAYS).collect(),
        below: std::iter::repeat_with(|| AtomicU32::new(0)).take(bvh2.nodes.len()).collect(),
    };
    collapse.cost(0, 0);
    let n_nodes = 1 + collapse.count(0, 0) as usize;
    let mut nodes = vec![Node::EMPTY; n_nodes];
    let mut leaves = vec![[u32::MAX; 8]; n_nodes];
    let (root, rest) = nodes.split_at_mut(1);
    let (root_leaves, rest_leaves) = leaves.split_at_mut(1);
    collapse.emit(0, &mut root[0], &mut root_leaves[0], rest, rest_leaves, 1, 0);
    let slots = collapse.lay_out_leaves(&mut nodes, &leaves);
    (nodes, slots)
}

struct Collapse<'b> {
    bvh2: &'b Bvh2,
    leaves: Leaves,
    /// `decisions[WAYS * n + i]`: binary node `n`'s [`Decision`] for at most `i + 1` children.
    decisions: Vec<AtomicU64>,
    /// `below[n]`: the wide nodes under binary node `n` as a wide node, not counting itself.
    below: Vec<AtomicU32>,
}

impl Collapse<'_> {
    fn decision(&self, n: usize, i: usize) -> Decision {
        Decision::unpack(self.decisions[WAYS * n + i].load(Relaxed))
    }

    fn decide(&self, n: usize, i: usize, decision: Decision) {
        self.decisions[WAYS * n + i].store(decision.pack(), Relaxed);
    }

    /// Runs `a` and `b`, as separate tasks above [`FORK_DEPTH`].
    fn fork<A: Send, B: Send>(depth: u32, a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
        if depth < FORK_DEPTH {
            rayon::join(a, b)
        } else {
            (a(), b())
        }
    }

    /// Fills in the decisions of binary node `n`'s subtree (obvhs' `calculate_cost_impl`, the
    /// same arithmetic in the same order); returns its triangle count.
    fn cost(&self, n: usize, depth: u32) -> u32 {
        let node = &self.bvh2.nodes[n];
        let half_area = node.aabb().half_area();
        if node.is_leaf() {
            assert_eq!(node.prim_count, 1, "the collapse takes a binary tree with a triangle a leaf");
            let leaf = Decision { cost: half_area * self.leaves.cost, kind: Kind::Leaf, left: 0, right: 0 };
            (0..WAYS).for_each(|i| self.decide(n, i, leaf));
            return 1;
        }
        let (first, second) = (node.first_index as usize, node.first_index as usize + 1);
        let (a, b) = Collapse::fork(depth, || self.cost(first, depth + 1), || self.cost(second, depth + 1));
        let n_triangles = a + b;
        let costs = |n: usize| -> [f32; WAYS] { std::array::from_fn(|i| self.decision(n, i).cost) };
        let (first, second) = (costs(first), costs(second));
        let cost_leaf = if n_triangles <= self.leaves.max { n_triangles as f32 * half_area * self.leaves.cost } else { f32::INFINITY };
        let (mut cost_distribute, mut left, mut right) = (f32::INFINITY, NONE, NONE);
        for k in 0..WAYS {
            let c = first[k] + second[WAYS - 1 - k];
            if c < cost_distribute {
                (cost_distribute, left, right) = (c, k as u8, (WAYS - 1 - k) as u8);
            }
        }
        let cost_inner = cost_distribute + half_area;
        let (kind, cost) = if cost_leaf < cost_inner { (Kind::Leaf, cost_leaf) } else { (Kind::Inner, cost_inner) };
        let mut before = Decision { cost, kind, left, right };
        self.decide(n, 0, before);
        for i in 1..WAYS {
            let (mut cost_distribute, mut left, mut right) = (before.cost, NONE, NONE);
            for k in 0..i {
                let c = first[k] + second[i - k - 1];
                if c < cost_distribute {
                    (cost_distribute, left, right) = (c, k as u8, (i - k - 1) as u8);
                }
            }
            if left != NONE {
                before = Decision { cost: cost_distribute, kind: Kind::Distribute, left, right };
            }
            self.decide(n, i, before);
        }
        n_triangles
    }

    /// The binary nodes that become the children of binary node `n` as a wide node with at
    /// most `i + 1` children (obvhs' `get_children`), appended to `children`.
    fn children(&self, n: usize, i: usize, children: &mut Children) {
        let node = &self.bvh2.nodes[n];
        if node.is_leaf() {
            children.push(n as u32);
            return;
        }
        let decision = self.decision(n, i);
        for (child, ways) in [(node.first_index, decision.left), (node.first_index + 1, decision.right)] {
            if self.decision(child as usize, ways as usize).kind == Kind::Distribute {
                self.children(child as usize, ways as usize, children);
            } else {
                children.push(child);
            }
        }
    }

    /// The children of binary node `n` as a wide node, each in the slot obvhs' `order_children`
    /// gives it (the slot of the octant whose direction leads to it first, taken greedily).
    fn slots(&self, n: usize) -> [u32; 8] {
        let mut children = Children::default();
        self.children(n, 0, &mut children);
        let children = children.as_slice();
        let centre = |c: u32| self.bvh2.nodes[c as usize].aabb().center();
        let p = centre(n as u32);
        let direction = |s: usize| Vec3A::new(sign(s & 0b100), sign(s & 0b010), sign(s & 0b001));
        let cost: [[f32; 8]; 8] = std::array::from_fn(|c| children.get(c).map_or([f32::MAX; 8], |&c| std::array::from_fn(|s| direction(s).dot(centre(c) - p))));
        let mut slot_of = [usize::MAX; 8];
        let mut taken = [false; 8];
        loop {
            let (mut min_cost, mut min_slot, mut min_child) = (f32::MAX, usize::MAX, usize::MAX);
            for c in (0..children.len()).filter(|&c| slot_of[c] == usize::MAX) {
                for s in (0..8).filter(|&s| !taken[s]) {
                    if cost[c][s] < min_cost {
                        (min_cost, min_slot, min_child) = (cost[c][s], s, c);
                    }
                }
            }
            if min_slot == usize::MAX {
                break;
            }
            taken[min_slot] = true;
            slot_of[min_child] = min_slot;
        }
        let mut slots = [u32::MAX; 8];
        for (c, &child) in children.iter().enumerate() {
            slots[slot_of[c]] = child;
        }
        slots
    }

    fn is_inner(&self, n: u32) -> bool {
        self.decision(n as usize, 0).kind == Kind::Inner
    }

    /// Records and returns how many wide nodes lie under binary node `n` as a wide node.
    fn count(&self, n: usize, depth: u32) -> u32 {
        let mut children = Children::default();
        self.children(n, 0, &mut children);
        let mut inner = Children::default();
        children.as_slice().iter().filter(|&&c| self.is_inner(c)).for_each(|&c| inner.push(c));
        let below = self.count_all(inner.as_slice(), depth);
        self.below[n].store(below, Relaxed);
        below
    }

    /// [`Collapse::count`] over `inner`, each counting itself too.
    fn count_all(&self, inner: &[u32], depth: u32) -> u32 {
        match inner {
            [] => 0,
            [c] => 1 + self.count(*c as usize, depth + 1),
            _ => {
                let (a, b) = inner.split_at(inner.len() / 2);
                let (a, b) = Collapse::fork(depth, || self.count_all(a, depth), || self.count_all(b, depth));
                a + b
            }
        }
    }

    /// Writes binary node `n` as the wide node `node`, its leaf children's binary nodes into
    /// `leaves`, and its subtree into `below` (from wide node `first`, with `below_leaves`
    /// beside it): its inner children first, then each one's subtree in turn, as obvhs numbers
    /// them.
    #[allow(clippy::too_many_arguments)]
    fn emit(&self, n: usize, node: &mut Node, leaves: &mut [u32; 8], below: &mut [Node], below_leaves: &mut [[u32; 8]], first: u32, depth: u32) {
        let slots = self.slots(n);
        let mut inner = Children::default();
        for (c, &child) in slots.iter().enumerate().filter(|(_, &child)| child != u32::MAX) {
            let aabb = self.bvh2.nodes[child as usize].aabb();
            for axis in 0..3 {
                node.lo[axis][c] = aabb.min[axis];
                node.hi[axis][c] = aabb.max[axis];
            }
            if self.is_inner(child) {
                node.imask |= 1 << c;
                node.child[c] = first + inner.len as u32;
                inner.push(child);
            } else {
                leaves[c] = child;
            }
        }
        let (block, rest) = below.split_at_mut(inner.len);
        let (block_leaves, rest_leaves) = below_leaves.split_at_mut(inner.len);
        self.emit_all(inner.as_slice(), block, block_leaves, rest, rest_leaves, first + inner.len as u32, depth);
    }

    /// [`Collapse::emit`] for each binary node of `inner` into its wide node of `block`, their
    /// subtrees one after the other into `below` (from wide node `first`).
    #[allow(clippy::too_many_arguments)]
    fn emit_all(&self, inner: &[u32], block: &mut [Node], block_leaves: &mut [[u32; 8]], below: &mut [Node], below_leaves: &mut [[u32; 8]], first: u32, depth: u32) {
        match inner {
            [] => {}
            [n] => self.emit(*n as usize, &mut block[0], &mut block_leaves[0], below, below_leaves, first, depth + 1),
            _ => {
                let half = inner.len() / 2;
                let size: usize = inner[..half].iter().map(|&c| self.below[c as usize].load(Relaxed) as usize).sum();
                let (inner_a, inner_b) = inner.split_at(half);
                let ((block_a, block_b), (leaves_a, leaves_b)) = (block.split_at_mut(half), block_leaves.split_at_mut(half));
                let ((below_a, below_b), (below_leaves_a, below_leaves_b)) = (below.split_at_mut(size), below_leaves.split_at_mut(size));
                Collapse::fork(
                    depth,
                    || self.emit_all(inner_a, block_a, leaves_a, below_a, below_leaves_a, first, depth),
                    || self.emit_all(inner_b, block_b, leaves_b, below_b, below_leaves_b, first + size as u32, depth),
                );
            }
        }
    }

    /// Gives each node's leaves their slots, in node order, from a multiple of [`LANES`] (a
    /// node's leaves in slot order, a leaf's triangles in the binary tree's order), and sets the
    /// nodes' leaf links; returns each slot's triangle.
    fn lay_out_leaves(&self, nodes: &mut [Node], leaves: &[[u32; 8]]) -> Vec<u32> {
        let sizes: Vec<usize> = leaves
            .par_iter()
            .map(|leaves| {
                let mut n = 0usize;
                leaves.iter().filter(|&&l| l != u32::MAX).for_each(|&leaf| self.triangles_under(leaf, &mut |_| n += 1));
                n.next_multiple_of(LANES)
            })
            .collect();
        let mut slots = vec![u32::MAX; sizes.iter().sum()];
        let mut ranges = Vec::with_capacity(nodes.len());
        let (mut rest, mut base) = (&mut slots[..], 0);
        for &size in &sizes {
            let (range, tail) = std::mem::take(&mut rest).split_at_mut(size);
            ranges.push((base, range));
            (rest, base) = (tail, base + size);
        }
        nodes.par_iter_mut().zip(leaves).zip(ranges).filter(|(_, (_, range))| !range.is_empty()).for_each(|((node, leaves), (base, range))| {
            node.primitive_base_idx = base as u32;
            let mut len = 0;
            for (c, &leaf) in leaves.iter().enumerate().filter(|(_, &l)| l != u32::MAX) {
                let start = len;
                self.triangles_under(leaf, &mut |t| {
                    range[len] = t;
                    len += 1;
                });
                node.child[c] = Node::leaf_link(start, len - start);
            }
        });
        slots
    }

    /// Calls `each` with the triangles under binary node `n`, first child first.
    fn triangles_under(&self, n: u32, each: &mut impl FnMut(u32)) {
        let node = &self.bvh2.nodes[n as usize];
        if node.is_leaf() {
            each(self.bvh2.primitive_indices[node.first_index as usize]);
        } else {
            self.triangles_under(node.first_index, each);
            self.triangles_under(node.first_index + 1, each);
        }
    }
}

/// A wide node's children, at most eight.
#[derive(Default)]
struct Children {
    ids: [u32; 8],
    len: usize,
}

impl Children {
    fn push(&mut self, id: u32) {
        self.ids[self.len] = id;
        self.len += 1;
    }

    fn as_slice(&self) -> &[u32] {
        &self.ids[..self.len]
    }
}

fn sign(bit: usize) -> f32 {
    if bit != 0 {
        -1.0
    } else {
        1.0
    }
}
