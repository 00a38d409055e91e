//! With its child [`collapse`], the only user of obvhs: builds its binary BVH, collapses that into
//! eight-wide nodes as obvhs' compressed wide BVH (CWBVH) builder does (with larger leaves), keeps
//! their child boxes in floats with a link per child ([`Node`]), and walks them depth first in the
//! order of obvhs' `traverse!` ([`Bvh::walk`]).
//!
//! Around that we bring our own
//! - triangle test ([`Tri`]): watertight at shared edges and vertices (edge tests in the ray's
//!   sheared frame, [`Shear`]), where obvhs' Möller–Trumbore lets rays slip through shared edges;
//! - ray conversion ([`to_obvhs`]): obvhs' `Ray::new` mishandles zero and −0.0 components;
//! - closest-hit bookkeeping: the smallest `(t, tie key, index)`, so ties do not depend on
//!   visiting order, nor (but between equal triangles) on the triangles' order in the scene;
//! - a child-box test ([`node_portable`], and [`node_avx2`], 8 boxes at once, for CPUs that have
//!   it) whose slab distances are widened by a bound on their rounding ([`slab_slack`]), so it
//!   never culls a box the ray touches: obvhs' own can, where a hit lies on the edge of a tight
//!   child box. Both are conservative, so they give the same answers.
//!
//! # Layout and walk
//! - A node ([`Node`], 256 bytes, cache-line aligned, as Embree's BVH8) holds its eight child
//!   boxes as float planes, each cut down to what the child holds, and one link per child: an
//!   inner child's node index, or a leaf's first slot and triangle count ([`Node::leaf_link`]).
//! - A leaf holds up to eight triangles, twice what obvhs' collapse makes ([`Leaves::TRACER`]). A
//!   node's leaf triangles sit in slots padded to groups of eight, stored by coordinate
//!   ([`TriLanes`]); a visit tests, eight at a time, the groups that hold a hit leaf.
//! - Closest hits ([`Bvh::walk_nearest`]) enter a node's nearest hit inner child by its box's
//!   entry distance and push the others with theirs, farthest first; boxes are culled against
//!   the best `t` so far, and so is a popped node's entry. Occlusion ([`Bvh::walk`]) pushes child
//!   indices in obvhs' octant order ([`OCTANT_ORDER`]) run back to front (a shadow ray leaves a
//!   surface) and culls nothing at the stack.
//! - A ray's frame, reciprocal direction, slab shifts and slack are worked out once per query
//!   ([`Shear`], [`Slabs`]), the slack from a box holding every node ([`frame`]).
//!
//! # What was measured
//! With `benches/trace.rs` unless said otherwise; "lpnnd / Embree" is the ratio of CPU-time rates,
//! averaged over the bench's columns (eight until the bake column came, ten since); "alternating"
//! runs took turns with the build before, on a shared host where single rates move by ±10 %.
//! Instruction counts are callgrind's, one thread, the bench's small batches.
//!
//! Kept, in the order they landed:
//! - The AVX2 box test: 15–25 % faster than the portable one.
//! - The slack and the sheared edge tests cost 5–10 % (CPU time, `room`) over an unguarded box
//!   test and 3D triple products: the price of never missing a shared edge, vertex or box edge.
//! - The build preset. `very_slow_build` traced 3–15 % faster than `medium_build` for 3–4× the
//!   build time (0.1–0.4 s); within it, a reinsertion batch ratio of 0.25 instead of 1 halved the
//!   build (zdm2 118 → 61 ms, Littlest Tokyo 360 → 170 ms) for 2–3 % slower closest hits, and 0.05
//!   reached 41 / 113 ms for 4–7 %. `fast_build` with pre-splits and a ratio of 0.25 built zdm2 in
//!   82 ms and Littlest Tokyo in 179 ms against `very_slow_build`'s 126 and 391, and baked as fast
//!   (`benches/bake.rs`, trace stage, three alternating runs: zdm2 at 1 m 10.08–10.62 against
//!   9.64–10.76 s, Littlest Tokyo 0.46–0.55 against 0.52–0.59 s). With float boxes (below) it
//!   traced no faster than `fast_build` without pre-splits and a ratio of 0.05 (lpnnd / Embree
//!   zdm2 0.66 against 0.69, Littlest Tokyo 0.60 against 0.57; no pre-splits and 0.25 or 0.1:
//!   0.71–0.78 and 0.59–0.60), which builds in about half the time (zdm2 40–52 against 77–85 ms,
//!   Littlest Tokyo 92–134 against 225–255): that is [`BuildPreset::Tuned`].
//! - The hit children's traversal bits combined in lanes, not one child at a time: Littlest Tokyo
//!   9–16 % faster (two alternating runs), the other scenes within the noise.
//! - A node's hit triangles tested eight at a time ([`TriLanes`]), not one by one as obvhs'
//!   `traverse!` hands them out: Littlest Tokyo closest hits 10–35 % faster, occlusion 5–10 %,
//!   zdm2 3–8 % (two alternating runs); the bake 5–7 % (`benches/bake.rs`, trace stage).
//! - The slack bounded once per ray from the frame, not per node from the node's box: 4–17 %
//!   (two alternating runs; a few millionths of the scene's size, it culls as well).
//! - A group's distance (and its division) skipped where no lane hits, and the box test in fused
//!   multiply-adds with the slack folded into the shift: 2–6 % (three alternating runs).
//! - Child boxes in floats instead of the CWBVH's 8-bit offsets (then 224 bytes a node against
//!   80), so the box test loads its planes and the slab shifts are worked out once per ray:
//!   closest hits 13–52 % faster, occlusion 2–33 % (zdm2 and Littlest Tokyo, one run each, the
//!   largest gains on the probe and shadow rays); lpnnd / Embree 0.62 → 0.74 zdm2, 0.50 → 0.54
//!   pandora, 0.54 → 0.58 Littlest Tokyo (one run). Cutting the boxes down to what they hold is
//!   2–3 % of that (0.71 against 0.70 zdm2, 0.63 against 0.61 Littlest Tokyo).
//! - The AVX2 kernel compiled for POPCNT and LZCNT too (the bit scans were emulated), a child's
//!   entry and exit planes loaded by offset instead of chosen per axis, and the traversal bits
//!   worked out in lanes: 2–9 % fewer instructions (zdm2); lpnnd / Embree 0.85 → 0.93 zdm2,
//!   0.63 → 0.71 pandora, 0.67 → 0.79 Littlest Tokyo, 0.70 → 0.77 room (two alternating runs).
//! - Only the triangle groups that hold a hit leaf visited, and the frame keeping its origin on
//!   the sheared axes: 2.7 % fewer instructions per closest hit, 3.9 % per occlusion query
//!   (pandora).
//! - The hit inner children taken from the lanes' signs and [`OCTANT_ORDER`], so that the way to
//!   the next node does not wait for the leaves' bits: 1.2 % more instructions, lpnnd / Embree
//!   0.634 → 0.677 pandora, 0.717 → 0.745 Littlest Tokyo (means of three alternating runs).
//! - A node's leaf slots worked out only where a leaf was hit ([`Node::leaf_slots`]; 86 % of the
//!   visits on pandora hit none), and a ray's setup without branches (its frame by swizzles, its
//!   reciprocal direction in lanes, the walk's stack not zeroed): pandora 316 → 273 M
//!   instructions per closest-hit batch, 140 → 124 M per occlusion batch; lpnnd / Embree 0.86 →
//!   0.94 zdm2, 0.67 → 0.70 pandora, 0.70 → 0.75 Littlest Tokyo, 0.66 → 0.74 room (three
//!   alternating runs).
//! - The box test's entry and exit distances taken pairwise, not in a chain the walk waits on:
//!   the same instructions, lpnnd / Embree 0.91 → 0.94 zdm2, 0.70 → 0.75 pandora, 0.76 → 0.77
//!   Littlest Tokyo, 0.73 → 0.78 room (three alternating runs).
//! - Links by child (256-byte nodes), the walk pushing child indices instead of obvhs' groups (a
//!   node's first child and the bits left, whose next child takes a population count): pandora
//!   273 → 240 M instructions per closest-hit batch, 124 → 113 M per occlusion batch; in time
//!   within the noise (0.98 → 0.97 zdm2, 0.71 → 0.73 pandora, 0.79 → 0.79 Littlest Tokyo, 0.77 →
//!   0.78 room, three alternating runs).
//!
//! - obvhs' collapse of its binary tree into wide nodes ([`collapse`]) done by our own code, forked
//!   over subtrees and written straight into [`Node`]s, for the same tree
//!   (`the_collapse_is_obvhs_own`): obvhs' runs on one thread, through its quantized nodes, and was
//!   half of a build (Littlest Tokyo on one thread: its costs 21–23 ms and its conversion 25 ms of
//!   67). Its passes after the tree (the slots' triangles, their tie keys and lanes) run in
//!   parallel too, and the slack's frame is the root's box (child boxes nest). Built ten times in
//!   turn with Embree's, alternating runs on a loaded host, our build time as a multiple of
//!   Embree's, five runs before and seven after: zdm2 2.0–3.8 → 1.6–2.0, pandora 2.6–3.2 →
//!   2.2–2.8, Littlest Tokyo 2.7–4.4 → 2.4–2.9, room 2.2–3.6 → 1.8–2.4. On one thread it is
//!   slower than obvhs' (67 against 47 ms on Littlest Tokyo: two passes more, the subtrees' sizes
//!   and the leaf slots); with more cores it gains more.
//! - Occlusion walked back to front (the octant order of the opposite direction): a shadow ray
//!   leaves a surface, where the triangles it only grazes are densest, and whatever is in its way
//!   is found sooner from the other end. Nodes and triangle groups a ray on the bake's shadow rays
//!   (300 ELPs): zdm2 6.14 + 1.03 → 5.77 + 0.96, pandora 8.14 + 2.10 → 6.50 + 1.39, Littlest Tokyo
//!   7.53 + 2.44 → 6.80 + 1.68, room 4.84 + 1.24 → 3.58 + 0.98; random rays 3–21 % fewer nodes; the
//!   "shadow" column's rays, which run from the light to the surface, 2–11 % more. Six alternating
//!   runs, lpnnd / Embree: bake occlusion 0.90 → 0.93 zdm2, 0.63 → 0.72 pandora, 0.80 → 0.90
//!   Littlest Tokyo, 0.54 → 0.87 room; random rays' occlusion 0.85 → 0.96, 0.69 → 0.67, 0.73 →
//!   0.71, 0.67 → 0.80; "shadow" occlusion 1.02 → 0.78, 0.90 → 0.60, 0.85 → 0.58, 0.84 → 0.72; the
//!   mean of the ten rates 0.915 → 0.900, 0.704 → 0.678, 0.774 → 0.736, 0.748 → 0.801. The bake's
//!   own queries are these, not the "shadow" column's: its trace stage (`benches/bake.rs`, five
//!   alternating runs) zdm2 at 1 m 5.71 → 5.51 s, Littlest Tokyo 0.290 → 0.278 s.
//! - A closest hit's tie key and index looked up only on an equal `t` and once at the end, not
//!   for every hit the walk finds (they sit in arrays of their own): callgrind with a simulated
//!   48 KiB L1 and a 1 MiB last level (this host's L2) on pandora's bench rays, 12.7 → 12.4 L1
//!   and 4.07 → 3.91 last-level read misses a closest hit, the same instructions; in time within
//!   the noise (four alternating runs, lpnnd / Embree: +0.03 pandora, +0.02 room, −0.02 Littlest
//!   Tokyo, +0.005 zdm2).
//! - Leaves of up to eight triangles at a leaf cost of 0.1 of a node, not obvhs' three at 0.3
//!   ([`Leaves::TRACER`]; a leaf's link its first slot and count, the slots of a node's hit leaves
//!   in 64 bits): pandora 6296 → 2902 nodes (1.6 → 0.7 MB, where this host's L2 is 1 MiB; Embree's
//!   tree has 3776), 1.7 → 3.1 triangles a leaf, Littlest Tokyo 14,616 → 5906 nodes. By the cache
//!   simulation below, pandora's bench rays: a closest hit's walk 10.95 → 10.60 L1 and 3.18 →
//!   2.73 last-level misses, 1.4 % more instructions; an occlusion query's 7.64 → 6.87 and 1.90 →
//!   1.51, 2.6 % more. Five alternating runs, lpnnd / Embree, the mean of the ten rates: zdm2
//!   0.955 → 1.003, pandora 0.722 → 0.762, Littlest Tokyo 0.776 → 0.803, room 0.856 → 0.890 (the
//!   random and probe columns gain most; the bake column moves within the noise). Leaf costs of
//!   0.05 and 0.2 came out alike (three alternating runs, within ±0.04 of 0.1 on every scene).
//!   Builds stay 1.2–2.7× Embree's. The bake's trace stage (`benches/bake.rs`, six alternating
//!   runs): zdm2 at 1 m 4.79 → 4.77 s, Littlest Tokyo 0.258 → 0.242 s. The earlier count of
//!   such leaves (below, "Leaves of up to four…") weighed visits, where the gain is in memory.
//! - Closest hits nearest child first (session 29, on a Zen 3 host: AVX2, no AVX-512, 512 KiB L2,
//!   where lpnnd / Embree runs lower than on the Zen 5 of the sessions before): a node's hit
//!   inner children sorted by their boxes' entry distances (the box test had them already), the
//!   nearest entered, the rest pushed with their distances, and a popped node entered beyond the
//!   best `t` skipped, as Embree's BVH8 walk does; the octant order approximates near to far by
//!   the ray's direction alone. Six alternating runs, lpnnd / Embree, the mean of the ten rates
//!   (only the five closest-hit ones changed): zdm2 0.876 → 0.915, pandora 0.655 → 0.680,
//!   Littlest Tokyo 0.734 → 0.770, room 0.764 → 0.784; among the closest-hit rates, pandora's
//!   probe 0.62 → 0.70 and shadow 0.58 → 0.70, Littlest Tokyo's sorted probe 0.71 → 0.78. The
//!   bake's trace stage (`benches/bake.rs`, five alternating runs): zdm2 at 1 m 4.91 → 4.60 s on
//!   average (ahead in each pair), Littlest Tokyo 0.264 → 0.236 s. The same probe files
//!   (two_rooms; zdm2 at 3 m).
//!
//! Tried, not kept:
//! - Before the float boxes: prefetching children, a 48-byte triangle, smaller leaves, and an
//!   eight-wide leaf test over per-coordinate arrays (twelve cache lines for a node's triangles
//!   instead of one to three): nothing measurable.
//! - Prefetching again, since: the next child while a node's triangles are tested, pandora +2 %,
//!   Littlest Tokyo −4 %; a pushed child's four cache lines (a profile's hottest instructions
//!   follow a node's first loads), +0.05 zdm2, +0.03 Littlest Tokyo, −0.01 pandora, −0.04 room
//!   (three alternating runs each).
//! - Four lanes (SSE) instead of eight, for less padding: within the noise (±10 % both ways).
//! - Culling at the stack alone, in the octant order (Embree's: skip a child entered beyond the
//!   closest hit so far). With each stack group carrying its children's entry distances: 5–10 %
//!   slower. With children pushed one by one: the same instructions per closest hit, 5.7 % more
//!   per occlusion query, lpnnd / Embree +0.04 pandora, −0.02 room, −0.01 Littlest Tokyo, −0.04
//!   zdm2. With the children sorted by distance as well it gains (kept, above).
//! - On top of that, a node's hit leaves deferred where an inner child is nearer (pushed as one
//!   entry at their nearest entry distance, tested on popping it unless the best `t` has fallen
//!   below it, as Embree sorts leaves among a node's children): slower on every scene (three
//!   alternating runs, the mean of the ten rates: zdm2 0.917 → 0.873, pandora 0.673 → 0.671,
//!   Littlest Tokyo 0.773 → 0.744, room 0.797 → 0.758): a node's leaves share one group of eight
//!   lanes, and testing them at once is cheaper than what deferring saves.
//! - Occlusion by the same sort, farthest entry first (the back-to-front idea by distance
//!   instead of by octant): slower (three alternating runs, the five occlusion rates: zdm2
//!   0.90 → 0.84, pandora 0.69 → 0.68, Littlest Tokyo 0.75 → 0.70, room 0.79 → 0.81; the
//!   shadow column's occlusion lost most, zdm2 0.83 → 0.73): an occlusion query needs no
//!   order's tightening `tmax`, only the sort's cost.
//! - With the nearest-first walk, the second-nearest child's four cache lines prefetched when the
//!   others are pushed (it is the next popped unless the nearest's subtree pushes more): closest
//!   hits within the noise (three alternating runs, the five closest-hit rates: zdm2 0.92 → 0.91,
//!   pandora 0.68 → 0.66, Littlest Tokyo 0.82 → 0.82, room 0.76 → 0.78). Two hit inner children
//!   ordered by one comparison instead of the insertion sort: within the noise too (+0.01, +0.00,
//!   +0.02, −0.02). The nearest child found first without branches (a select a child) and its
//!   four lines prefetched before the sort, whose comparisons the predictor misses: the five
//!   closest-hit rates 0.929 → 0.909 zdm2, 0.698 → 0.687 pandora, 0.793 → 0.775 Littlest Tokyo,
//!   0.780 → 0.780 room (session 30, three alternating runs).
//! - Nodes of 128 bytes, two cache lines instead of four (session 30, on the Zen 3 host): the child
//!   boxes as half-precision offsets from the node's lower corner in units of a power of two,
//!   rounded outwards by the decoding's own arithmetic (a half times a power of two is exact, so
//!   one rounding whether fused or not), the inner children one after another from a first index
//!   (a population count a link), and the leaves' triangle counts in a byte each (where each range
//!   ends, by one multiplication of the eight bytes); the slack's frame then over every node's
//!   decoded boxes. Pandora's nodes 0.7 → 0.37 MB, under this host's 512 KiB L2. Decoded to floats
//!   before the box test (a conversion and a fused multiply-add a row): slower on every scene
//!   (three alternating runs, the mean of the ten rates: zdm2 0.916 → 0.858, pandora 0.696 →
//!   0.665, Littlest Tokyo 0.786 → 0.746, room 0.797 → 0.750). Folded into the slab's
//!   multiply-add instead (per node and axis, the scale times the reciprocal and the corner's
//!   shift; then one fused multiply-add a row, as with floats): slower still (0.887 → 0.807,
//!   0.685 → 0.642, 0.782 → 0.728, 0.791 → 0.733). Builds took 1.2–1.4× as long (the outward
//!   rounding found by search). The walk waits on each visit's chain of dependent operations,
//!   which both decodings lengthen, more than on the size of what it loads.
//! - The links in an array of their own beside 192-byte boxes (three cache lines a node and a
//!   shared one, against four): 1–3 % faster, within the noise.
//! - Two rays interleaved in one thread, so that their misses overlap: occlusion 24 % faster on
//!   zdm2, no faster on Littlest Tokyo (the same answers). The bake has few independent queries to
//!   pair (a path's rays wait on the one before); it waits for a transport that issues them
//!   together.
//! - mimalloc's large OS pages (Embree asks for huge pages for its BVH): no faster on pandora
//!   (whether the kernel granted them not checked).
//! - Slower trees. obvhs' `very_slow_build`: about 4 % faster on pandora. The tree Embree builds
//!   by default, a top-down binned SAH (16 bins) binary tree, collapsed by obvhs: 3.6 % fewer
//!   instructions per closest hit on pandora, 1.6 % per occlusion query (3.9 % and 2.2 % with
//!   obvhs' reinsertion after it), built on one thread in about the instructions PLOC takes on
//!   all of them. obvhs' leaf cost in its wide collapse (`PRIM_COST`, 0.3 of a node) at 0.15 or
//!   0.6: within 0.5 % of the instructions (leaves stay at three triangles). Merging subtrees of
//!   at most eight triangles into one leaf group would save little: random rays visit 7.4 nodes
//!   on pandora (walked without culling), 0.24 of them such.
//! - A query's setup compiled for AVX2 with its walk (one dispatch a query instead of one a
//!   BVH): 3 % more instructions per closest hit on pandora, 1 % per occlusion query.
//! - The leaf ranges of nodes that fit into one group of eight packed together, instead of each
//!   from a group's start: the same instructions, lpnnd / Embree −0.06 zdm2, −0.02 Littlest
//!   Tokyo, −0.01 pandora, +0.03 room.
//! - For closest hits, a node's triangles tested after the next node's boxes, so that the box test
//!   need not wait for the lowered `tmax` (it culls against the one before, exact, only looser):
//!   +0.04 pandora, −0.03 room, −0.03 Littlest Tokyo, −0.03 zdm2.
//! - Packets of eight rays walked together (one walk over the nodes any of them enters, each node
//!   entered with the lanes whose own box test hit it, so that each ray does exactly its own box
//!   and triangle tests and the answers stay the same bits; checked on every ray of the bench).
//!   Only coherent rays gain: rays from one point with their directions sorted along a curve, a
//!   thousand a point (the bench's "probe, sorted"), closest hits 0.66 → 0.91 on pandora, and over
//!   two alternating runs 0.85–1.03 → 1.02–1.06 zdm2, 0.71–0.78 → 0.85–0.96 Littlest Tokyo,
//!   0.69–0.77 → 0.80–0.90 room. With 128 rays a point (a bake's), within the noise (pandora
//!   0.77–0.78 → 0.81–0.88); unsorted or scattered rays 5–15 % slower (the union of their walks is
//!   wider than each). The bake does not issue its rays that way: a path's rays wait on the one
//!   before, and an ELP's 128–256 primaries cover the sphere too coarsely for a packet of
//!   neighbours to share nodes. The references' 1024 rays a point are coherent enough: their
//!   primaries asked ahead through transport's oracle, sorted along the curve and walked in
//!   packets (the same probe files), left the stage that traces them within the noise (zdm2 at
//!   1.5 m, `eval_points`, three alternating runs: 585, 520, 527 ms before, 556, 567, 598 after);
//!   the bounces and shadow rays after them are most of the work.
//! - An ELP's directions sorted along the curve, for single rays: zdm2's bake (`benches/bake.rs`,
//!   trace stage) 4.90 → 5.16 s over eight alternating runs, within the noise.
//! - Two walks interleaved in one thread for a batch (`Tracer::closest_hits`, `occluded_batch`),
//!   each lane taking the batch's next ray when its own is done, so that one walk's loads overlap the
//!   other's (the earlier pairing of two rays, for a whole batch): over three alternating runs,
//!   lpnnd / Embree 0.723 → 0.755 pandora, 0.720 → 0.762 room, 0.882 → 0.955 zdm2, but 0.767 →
//!   0.728 Littlest Tokyo. Occlusion gained most (random rays 0.70 → 0.84 pandora, 0.63 → 0.81
//!   room), closest hits on shadow rays lost (0.70 → 0.61 pandora, 0.70 → 0.55 Littlest Tokyo):
//!   a walk kept in memory between steps, not registers, costs what the overlap saves. Four walks
//!   were slower than two on every scene (two runs: 0.738 against 0.756 pandora, 0.712 against
//!   0.754 Littlest Tokyo). Not worth a transport that issues its rays in batches.
//! - Compiled for AVX-512 (F, VL, BW, DQ, which this host has and Embree uses here) for its 32
//!   vector registers: lpnnd / Embree 0.888 → 0.949 zdm2, 0.698 → 0.710 pandora, 0.752 → 0.782
//!   Littlest Tokyo, 0.768 → 0.762 room (three alternating runs), within the noise; LLVM used
//!   none of the extra registers and still kept the box test's broadcasts on the stack.
//! - The triangle test called out of line, so that the box test's constants could stay in
//!   registers: 1.6 % more instructions per closest hit (pandora).
//! - One walk per ray octant (a table of eight instances), so that the planes a box test loads
//!   and its children's order are constants, with a stack sized per BVH (the most a walk can
//!   push: the largest sum of inner children − 1 over a node and its ancestors) whose pushes
//!   check no bound, and node links followed unchecked: 11 % fewer instructions per closest hit
//!   and 8 % per occlusion query on pandora's bake rays, 6 % and 9 % on room's, but no faster
//!   (three alternating runs: 0.950 → 0.908 zdm2, 0.701 → 0.688 pandora, 0.744 → 0.713 Littlest
//!   Tokyo, 0.755 → 0.758 room). The eight instances made LLVM call the triangle test out of
//!   line, and random rays' octants defeat the prediction of the table's indirect call. The
//!   stack alone: 3.5 % fewer instructions per closest hit on room, 2.2 % per occlusion query.
//! - Leaves of up to four triangles (eight such leaves fill a node's 32 slot bits): 1–6 % fewer
//!   node visits and triangle groups (nodes + 1.5 × groups, averaged over the ten columns, a
//!   count that does not depend on the host), in time within the noise (three alternating runs:
//!   −0.03 pandora, +0.05 zdm2 and Littlest Tokyo, +0.01 room); with obvhs' reinsertion at 0.15
//!   of the nodes instead of 0.05, 5–15 % fewer (room 15 %) and +0.02 to +0.10, but builds of
//!   3.1–3.6× Embree's. Leaves of up to six or eight (with 64 slot bits), also with the
//!   collapse's leaf cost at 0.08–0.6 of a node's instead of 0.3: no fewer than with four (1–8 %).
//! - obvhs' other build knobs by that count: sort precision U128, search distance Medium with a
//!   depth threshold of 1, pre-splits, reinsertion at 0.15: within 3 % on zdm2, pandora and
//!   Littlest Tokyo; room 3–13 % fewer (`very_slow_build` 23 % fewer on room's bake rays).
//! - Less memory a ray (session 28, by callgrind's cache simulation above, pandora, against the
//!   deferred tie key: 10.95 L1 and 3.18 last-level misses a closest hit's walk, 7.64 and 1.90 an
//!   occlusion query's). Groups of four triangles (SSE) instead of eight, a node's leaves packed
//!   as now: 9.75 and 2.61, 6.26 and 1.55, 3 % more instructions. Each leaf in a group of four of
//!   its own, so that a leaf's test loads only its own 144 bytes: 10.22 and 3.22 (the groups take
//!   77 % more memory, 57 % of it padding). Groups of four with leaves of up to four triangles and
//!   the collapse's leaf cost at 0.15 (6296 → 4698 nodes on pandora): 9.49 and 2.45, 5.87 and
//!   1.41, 2–4 % more instructions. In time, five alternating runs of the last against the
//!   deferred key, lpnnd / Embree +0.03 pandora, +0.02 room, +0.01 Littlest Tokyo, −0.02 zdm2:
//!   within the noise (leaves of eight, kept above, went further). Groups of four on top of the
//!   leaves of eight: slower on every scene (four alternating runs: pandora 0.766 → 0.739, room
//!   0.936 → 0.885, Littlest Tokyo 0.857 → 0.818, zdm2 1.004 → 0.974).
//!
//! Against Embree, instruction by instruction, front to back (callgrind, one thread, the bench's
//! bake rays with 300 ELPs; under valgrind Embree runs its AVX2 kernels): lpnnd executes 1.66–1.86×
//! Embree's instructions a ray (pandora: a closest hit 880 against 527, an occlusion query 1109
//! against 669). Counting the executions of Embree's node test, on pandora's bake shadow rays it
//! enters 6.4 inner nodes and 1.4 leaves a ray, where lpnnd visits 8.1 nodes and tests 2.1 triangle
//! groups; on room's, 3.1 and 1.1 against 4.8 and 1.2. Its setup of a ray is about 120
//! instructions, ours 265–300 (the box test's broadcasts, which LLVM keeps on the stack, the slab
//! rows and slack, the reciprocal and the shear's divisions); its node visit about 53 with the
//! pushes, ours about 70. Embree takes an occlusion query's hit children in slot order; walked back
//! to front (kept, above), ours visit 6.5 nodes on pandora's and 3.6 on room's, about as many as
//! Embree's: the trees are alike, the order was the difference. Fewer instructions alone did not
//! make ours faster (the octant walks above): our loop runs more instructions a cycle, and what is
//! left is the visits, each a dependent load. In memory (session 28, pandora, the cache simulation
//! above, the bench's rays): a closest hit misses L1 12.4 times and the 1 MiB level 3.9 times where
//! Embree's misses 5.1 and 1.3; an occlusion query 9.1 and 2.9 against 5.5 and 1.6. Of the closest
//! hits' last-level misses 1.27 a ray are node loads, 1.55 triangle groups, 0.37 the hit's index and
//! tie key. Embree's tree (`verbose=2`) has 3776 nodes (0.97 MB, 66 % of the child slots filled)
//! and 16,050 blocks of four triangles (84 % filled, 3.18 MB); ours had 6296 nodes (1.57 MB),
//! whose 35,540 leaves held 1.7 triangles on average, and 2.83 MB of triangle groups and 0.96 MB
//! of indices and tie keys (before leaves of eight, above). mimalloc's arena, where the BVH lives,
//! is on transparent huge pages here (350 MB of them in the bench's process). A sampled profile (`perf record -e cpu-clock`, the host has no hardware
//! counters) puts the walk's hottest instructions right after a node's first load. Branch
//! mispredictions (callgrind's simulation) are alike: 6.8 a closest hit against 6.5, 6.9 an
//! occlusion query against 7.3. Cutting the misses by a quarter (the groups of four above) did not
//! show in time either.
//!
//! Where the closest-hit walk goes (random rays, 40,000 each): zdm2 5.96 nodes and 1.62 triangle
//! groups a ray, pandora 5.62 and 0.87, Littlest Tokyo 7.65 and 1.90, room 5.23 and 1.36; of the
//! nodes, 0.70, 0.71, 1.12 and 0.26 are entered beyond the hit found by then, all that culling at
//! the stack could skip.
//!
//! The build is deterministic (`build_is_deterministic`).

use super::{BuildPreset, Hit, Ray};
use crate::scene::Triangle;
use glam::{Vec3A, Vec3Swizzles};
use obvhs::{aabb::Aabb, bvh2::reinsertion::ReinsertionOptimizer, bvh2::Bvh2, ploc::PlocBuilder, splits::split_aabbs_preset, Boundable, BvhBuildParams};
use rayon::prelude::*;

mod collapse;
use collapse::Leaves;

fn build_params(preset: BuildPreset) -> BvhBuildParams {
    match preset {
        BuildPreset::Fastest => BvhBuildParams::fastest_build(),
        BuildPreset::VeryFast => BvhBuildParams::very_fast_build(),
        BuildPreset::Fast => BvhBuildParams::fast_build(),
        BuildPreset::Medium => BvhBuildParams::medium_build(),
        BuildPreset::Slow => BvhBuildParams::slow_build(),
        BuildPreset::VerySlow => BvhBuildParams::very_slow_build(),
        BuildPreset::Tuned => BvhBuildParams { reinsertion_batch_ratio: 0.05, ..BvhBuildParams::fast_build() },
    }
}

pub(super) struct Bvh {
    /// The wide nodes ([`Node`]), each node's leaf triangles in a slot range of its own that
    /// starts at a multiple of [`LANES`] ([`collapse`]).
    nodes: Vec<Node>,
    /// The triangles in BVH leaf order, [`LANES`] slots to an entry ([`Bvh::tri`]), so a leaf's
    /// triangles are adjacent in memory instead of one indirection away; the slots that pad a
    /// node's range hold [`Tri::NEVER`].
    lanes: Vec<TriLanes>,
    /// `index[slot]`: the triangle's index in the caller's slice (`u32::MAX` where none).
    index: Vec<u32>,
    /// `tie[slot]`: the triangle's [`tie_key`](super::tie_key), which decides exact ties first.
    tie: Vec<u64>,
    /// Not the slot count: with spatial splits a triangle can sit in several leaves.
    n_triangles: usize,
    /// Slots that only pad a node's range.
    n_padding: usize,
    /// A box holding every child box, for [`slab_slack`].
    frame: [Vec3A; 2],
    kernel: Kernel,
}

/// Which child-box test the traversal uses.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kernel {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Kernel {
    fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && std::arch::is_x86_feature_detected!("popcnt")
            && std::arch::is_x86_feature_detected!("lzcnt")
        {
            return Kernel::Avx2;
        }
        Kernel::Portable
    }
}

impl Bvh {
    /// `kept` lists the indices into `triangles` to put in the BVH.
    pub(super) fn build(triangles: &[Triangle], kept: &[u32]) -> Bvh {
        Bvh::build_as(triangles, kept, BuildPreset::default())
    }

    pub(super) fn build_as(triangles: &[Triangle], kept: &[u32], preset: BuildPreset) -> Bvh {
        Bvh::build_with(triangles, kept, Kernel::detect(), preset)
    }

    fn build_with(triangles: &[Triangle], kept: &[u32], kernel: Kernel, preset: BuildPreset) -> Bvh {
        let params = build_params(preset);
        Bvh::collapsed(triangles, kept, &params, Leaves::TRACER.capped(params.max_prims_per_leaf), kernel)
    }

    /// obvhs' binary BVH built with `params`, collapsed into `leaves`.
    fn collapsed(triangles: &[Triangle], kept: &[u32], params: &BvhBuildParams, leaves: Leaves, kernel: Kernel) -> Bvh {
        let (nodes, layout) = collapse::collapse(&build_bvh2(triangles, kept, params), leaves);
        Bvh::of(triangles, kept, nodes, &layout, kernel)
    }

    /// The BVH of `nodes`, whose leaf slots hold the triangles `kept[layout[slot]]`.
    fn of(triangles: &[Triangle], kept: &[u32], nodes: Vec<Node>, layout: &[u32], kernel: Kernel) -> Bvh {
        let index: Vec<u32> = layout.par_iter().map(|&p| if p == u32::MAX { u32::MAX } else { kept[p as usize] }).collect();
        let tris: Vec<Tri> = index.par_iter().map(|&i| if i == u32::MAX { Tri::NEVER } else { Tri::new(&triangles[i as usize]) }).collect();
        let tie = index.par_iter().map(|&i| if i == u32::MAX { 0 } else { super::tie_key(&triangles[i as usize].v) }).collect();
        let n_padding = layout.iter().filter(|&&p| p == u32::MAX).count();
        Bvh { frame: frame(&nodes), nodes, lanes: TriLanes::of(&tris), index, tie, n_triangles: kept.len(), n_padding, kernel }
    }

    /// The triangle in leaf slot `slot`.
    fn tri(&self, slot: usize) -> Tri {
        self.lanes[slot / LANES].tri(slot % LANES)
    }

    pub(super) fn triangle_count(&self) -> usize {
        self.n_triangles
    }

    #[cfg(test)]
    pub(super) fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        self.closest_hit_with(None, ray)
    }

    /// The closest hit over this BVH's triangles and those of `added`, if given: the smallest
    /// `(t, tie key, index)` over both, so the same as one BVH over all of them would give.
    pub(super) fn closest_hit_with(&self, added: Option<&Bvh>, ray: &Ray) -> Option<Hit> {
        let r = to_obvhs(ray);
        let shear = Shear::new(&r);
        let mut best = Best { t: r.tmax, index: u32::MAX, tie: u64::MAX, slot: None };
        self.nearest(&r, &shear, &mut best);
        let mut tri = best.slot.map(|slot| self.tri(slot));
        if let Some(added) = added {
            best.slot = None;
            added.nearest(&r, &shear, &mut best);
            if let Some(slot) = best.slot {
                tri = Some(added.tri(slot));
            }
        }
        tri.map(|tri| {
            let (u, v) = tri.barycentrics(&shear);
            Hit { t: best.t, triangle: best.index, u, v, front: tri.n.dot(r.direction) < 0.0 }
        })
    }

    /// Lowers `best` to the smallest `(t, tie key, index)` over this BVH's triangles, if one is
    /// smaller; `best.slot` is set where one was.
    fn nearest(&self, r: &obvhs::ray::Ray, shear: &Shear, best: &mut Best) {
        match self.kernel {
            // SAFETY: `Kernel::Avx2` is only chosen when the CPU has AVX2, FMA, POPCNT and LZCNT.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { self.closest_avx2(r, shear, best) },
            Kernel::Portable => self.closest::<Portable>(r, shear, best),
        }
    }

    /// The `t` and triangle index of the first hit the traversal finds in `[tmin, tmax]`, not
    /// necessarily the closest.
    #[cfg(test)]
    pub(super) fn blocker(&self, ray: &Ray) -> Option<(f32, u32)> {
        self.blocker_with(None, ray)
    }

    /// The same over this BVH's triangles and those of `added`.
    pub(super) fn blocker_with(&self, added: Option<&Bvh>, ray: &Ray) -> Option<(f32, u32)> {
        let r = to_obvhs(ray);
        let shear = Shear::new(&r);
        let first = |bvh: &Bvh| bvh.first_hit(&r, &shear).map(|(t, slot)| (t, bvh.index[slot]));
        first(self).or_else(|| first(added?))
    }

    /// The `t` and leaf slot of the first hit found.
    fn first_hit(&self, r: &obvhs::ray::Ray, shear: &Shear) -> Option<(f32, usize)> {
        match self.kernel {
            // SAFETY: as in `nearest`.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { self.any_hit_avx2(r, shear) },
            Kernel::Portable => self.any_hit::<Portable>(r, shear),
        }
    }

    /// [`Bvh::nearest`] with the tests of `T`.
    #[inline(always)]
    fn closest<T: Tests>(&self, ray: &obvhs::ray::Ray, shear: &Shear, best: &mut Best) {
        // Boxes are culled against `r.tmax`, which stays at the best t so far: a box entered
        // exactly at that t is still visited, so an equal t with a lower key is found.
        let tmax = std::cell::Cell::new(best.t);
        let slabs = Slabs::new(&self.frame, ray);
        // The best slot found here; its tie key and index are only looked up on an equal `t`
        // (rare) and once at the end, not for every hit: they sit in arrays of their own, and
        // loading them for each hit cost about a cache miss a ray.
        let (mut t_best, mut slot_best) = (best.t, None);
        let key = |slot: Option<usize>| slot.map_or((best.tie, best.index), |s| (self.tie[s], self.index[s]));
        self.walk_nearest(
            &tmax,
            |node, tmax| T::entries(node, &slabs, tmax),
            |base, mask| {
                // The smallest key over the hits, in whatever order they come: the same
                // whether the tests ran against this `tmax` or a larger one.
                let r = obvhs::ray::Ray { tmax: tmax.get(), ..*ray };
                T::triangles(self, base, mask, &r, shear, |slot, t| {
                    if t < t_best || (t == t_best && key(Some(slot)) < key(slot_best)) {
                        (t_best, slot_best) = (t, Some(slot));
                    }
                    false
                });
                tmax.set(t_best);
            },
        );
        if let Some(slot) = slot_best {
            let (tie, index) = key(Some(slot));
            *best = Best { t: t_best, index, tie, slot: Some(slot) };
        }
    }

    #[inline(always)]
    fn any_hit<T: Tests>(&self, ray: &obvhs::ray::Ray, shear: &Shear) -> Option<(f32, usize)> {
        let mut found = None;
        let slabs = Slabs::new(&self.frame, ray);
        // Back to front: a shadow ray leaves a surface, where the triangles it only grazes are
        // densest, and whatever is in its way is found sooner from the far end (the bake's shadow
        // rays visit 6–26 % fewer nodes).
        self.walk(
            octant(ray.direction) ^ 7,
            |node, octant| T::boxes(node, &slabs, ray.tmax, octant),
            |base, mask| {
                T::triangles(self, base, mask, ray, shear, |slot, t| {
                    found = Some((t, slot));
                    true
                })
            },
        );
        found
    }

    /// Occlusion's walk: depth first in the order of Ylitie, Karras and Laine's CWBVH traversal
    /// (2017), as obvhs' `traverse!` runs it: children in the order of `octant` ([`octant_order`];
    /// a ray's own for front to back, its opposite, `^ 7`, for back to front), each node's hit
    /// triangles handed to `triangles` at once (slot base, bit `i` of the mask for slot `base + i`)
    /// before its first child is entered; `triangles` returning true ends the walk. Children are
    /// pushed by index, as Embree does, instead of obvhs' group of a node's children (its first
    /// child and the bits left), so that the way to the next node is a load from the node, not a
    /// population count of the bits before it.
    #[inline(always)]
    fn walk(&self, octant: u32, mut boxes: impl FnMut(&Node, u32) -> (u32, u32), mut triangles: impl FnMut(u32, u64) -> bool) {
        let Some(mut node) = self.nodes.first() else { return };
        let mut stack = Stack::new();
        loop {
            let (inner, leaves) = boxes(node, octant);
            // Most visits hit no leaf: their triangles' bits are worked out only where one is.
            if leaves != 0 && triangles(node.primitive_base_idx, node.leaf_slots(leaves)) {
                return;
            }
            let next = if inner != 0 {
                let first = 31 - inner.leading_zeros();
                // The others from the last, so that they come off the stack in order.
                let mut rest = inner & !(1 << first);
                while rest != 0 {
                    stack.push(node.child[((rest.trailing_zeros() ^ octant) & 7) as usize]);
                    rest &= rest - 1;
                }
                node.child[((first ^ octant) & 7) as usize]
            } else {
                match stack.pop() {
                    Some(next) => next,
                    None => return,
                }
            };
            node = &self.nodes[next as usize];
        }
    }

    /// A depth-first walk for closest hits: a node's hit leaves handed to `triangles` first (which
    /// lowers `tmax`), then its nearest hit inner child entered and the others pushed with their
    /// entry distances, farthest first; a popped node entered beyond `tmax` is skipped (every hit
    /// in its box is farther than the best so far).
    #[inline(always)]
    fn walk_nearest(&self, tmax: &std::cell::Cell<f32>, mut boxes: impl FnMut(&Node, f32) -> (u32, [f32; 8]), mut triangles: impl FnMut(u32, u64)) {
        let Some(mut node) = self.nodes.first() else { return };
        let mut stack = Stack::<(u32, f32)>::new();
        loop {
            let (hits, enter) = boxes(node, tmax.get());
            let inner = hits & u32::from(node.imask);
            let leaves = hits & !inner;
            if leaves != 0 {
                triangles(node.primitive_base_idx, node.leaf_slots(leaves));
            }
            let next = if inner & inner.wrapping_sub(1) == 0 && inner != 0 {
                Some(node.child[inner.trailing_zeros() as usize])
            } else if inner != 0 {
                // Two to eight: sorted by entry, the farthest pushed first.
                let mut order = [(0.0f32, 0u32); 8];
                let mut n = 0;
                let mut rest = inner;
                while rest != 0 {
                    let c = rest.trailing_zeros() as usize;
                    rest &= rest - 1;
                    let mut at = n;
                    while at > 0 && order[at - 1].0 < enter[c] {
                        order[at] = order[at - 1];
                        at -= 1;
                    }
                    order[at] = (enter[c], node.child[c]);
                    n += 1;
                }
                order[..n - 1].iter().for_each(|&(d, child)| stack.push((child, d)));
                Some(order[n - 1].1)
            } else {
                None
            };
            let next = match next {
                Some(next) => next,
                None => loop {
                    match stack.pop() {
                        Some((next, d)) if d <= tmax.get() => break next,
                        Some(_) => continue,
                        None => return,
                    }
                },
            };
            node = &self.nodes[next as usize];
        }
    }

    /// The whole traversal is compiled for AVX2, not just the tests, so that it inlines.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,popcnt,lzcnt")]
    unsafe fn closest_avx2(&self, ray: &obvhs::ray::Ray, shear: &Shear, best: &mut Best) {
        self.closest::<Avx2>(ray, shear, best)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,popcnt,lzcnt")]
    unsafe fn any_hit_avx2(&self, ray: &obvhs::ray::Ray, shear: &Shear) -> Option<(f32, usize)> {
        self.any_hit::<Avx2>(ray, shear)
    }

    /// This BVH with its triangles renumbered, `current[i]` the new index of triangle `i`, and
    /// those with none left out: their slots hold a triangle no ray hits. The boxes still
    /// bound what is left, so the traversal stays exact. `n_triangles` is the count left.
    pub(super) fn renumbered(&self, current: &[Option<u32>], n_triangles: usize) -> Bvh {
        let index: Vec<u32> = self.index.par_iter().map(|&i| current.get(i as usize).copied().flatten().unwrap_or(u32::MAX)).collect();
        let tris: Vec<Tri> = index.par_iter().enumerate().map(|(slot, &i)| if i == u32::MAX { Tri::NEVER } else { self.tri(slot) }).collect();
        Bvh { nodes: self.nodes.clone(), lanes: TriLanes::of(&tris), index, tie: self.tie.clone(), n_triangles, n_padding: self.n_padding, frame: self.frame, kernel: self.kernel }
    }

    /// The indices of the triangles it holds (a triangle in several leaves, several times).
    pub(super) fn indices(&self) -> impl Iterator<Item = u32> + '_ {
        self.index.iter().copied().filter(|&i| i != u32::MAX)
    }

    /// Leaf slots, and those left out by [`Bvh::renumbered`] (padding counts as neither).
    pub(super) fn slots(&self) -> (usize, usize) {
        (self.index.len() - self.n_padding, self.index.iter().filter(|&&i| i == u32::MAX).count() - self.n_padding)
    }
}

/// The ray's octant as obvhs' traversal encodes it (a byte of its private `ray_get_octant_inv4`):
/// bit 2, 1, 0 set where the direction's x, y, z is not negative.
#[inline(always)]
fn octant(direction: Vec3A) -> u32 {
    (if direction.x < 0.0 { 0 } else { 4 }) | (if direction.y < 0.0 { 0 } else { 2 }) | (if direction.z < 0.0 { 0 } else { 1 })
}

/// obvhs' binary BVH over `kept` (indices into `triangles`), as its `build_cwbvh_from_tris`
/// makes it before the collapse: PLOC (over pre-split boxes where `params` asks for them), then
/// reinsertion.
fn build_bvh2(triangles: &[Triangle], kept: &[u32], params: &BvhBuildParams) -> Bvh2 {
    let input: Vec<obvhs::triangle::Triangle> = kept
        .iter()
        .map(|&i| {
            let [v0, v1, v2] = triangles[i as usize].v.map(Vec3A::from);
            obvhs::triangle::Triangle { v0, v1, v2 }
        })
        .collect();
    let mut indices = (0..input.len() as u32).collect::<Vec<_>>();
    let mut ploc = PlocBuilder::with_capacity(input.len());
    let (search, precision, depth) = (params.ploc_search_distance, params.sort_precision, params.search_depth_threshold);
    let mut bvh2 = if params.pre_split {
        let mut aabbs: Vec<Aabb> = input.iter().map(Boundable::aabb).collect();
        let (largest, sum) = aabbs.iter().fold((0.0f32, 0.0f32), |(largest, sum), a| (a.half_area().max(largest), sum + a.half_area()));
        split_aabbs_preset(&mut aabbs, &mut indices, &input, sum / input.len() as f32, largest);
        ploc.build(search, &aabbs, indices, precision, depth)
    } else {
        ploc.build(search, &input, indices, precision, depth)
    };
    bvh2.uses_spatial_splits = params.pre_split;
    ReinsertionOptimizer::default().run(&mut bvh2, params.reinsertion_batch_ratio, None);
    bvh2
}

/// How many triangles the wide test takes at once, and what each node's slot range is padded to.
const LANES: usize = 8;

/// A wide node as the walk reads it: the child boxes in floats, coordinate by coordinate
/// (`lo[axis][child]`), so the box test loads its planes instead of converting a CWBVH's 8-bit
/// offsets on every visit, and each child's link ([`Node::child`]). 256 bytes, cache-line
/// aligned, like an Embree BVH8 node: the planes on three lines, the links on the fourth.
///
/// Each box is the box of the binary node the child was: the bounds of its triangles (with
/// spatial splits, of the parts of them it holds).
#[derive(Clone, PartialEq, Debug)]
#[repr(C, align(64))]
struct Node {
    lo: [[f32; 8]; 3],
    hi: [[f32; 8]; 3],
    /// An inner child's node index; a leaf child's [`Node::leaf_link`]; 0 for an empty child.
    child: [u32; 8],
    primitive_base_idx: u32,
    /// Bit `c` set where child `c` is inner.
    imask: u8,
}

impl Node {
    /// Where the `lo` and `hi` planes start, in floats from the node's start.
    const LO: usize = std::mem::offset_of!(Node, lo) / 4;
    const HI: usize = std::mem::offset_of!(Node, hi) / 4;

    /// The eight planes `row` floats from the node's start (`Node::LO` or `Node::HI` plus
    /// 8 × axis).
    fn row(&self, row: usize) -> &[f32; 8] {
        let (planes, start) = if row >= Node::HI { (&self.hi, Node::HI) } else { (&self.lo, Node::LO) };
        &planes[(row - start) / 8]
    }

    /// A node with no children.
    const EMPTY: Node = Node { lo: [[f32::MAX; 8]; 3], hi: [[f32::MIN; 8]; 3], child: [0; 8], primitive_base_idx: 0, imask: 0 };

    /// Child `c`'s box (inverted, `f32::MAX` to `f32::MIN`, where the child is empty).
    fn child_box(&self, c: usize) -> [Vec3A; 2] {
        [self.lo, self.hi].map(|planes| Vec3A::from_array(std::array::from_fn(|axis| planes[axis][c])))
    }

    /// A leaf child's link: its `count` (1–8) triangles' first slot, `first` (below 64) past
    /// `primitive_base_idx`, in the low byte, the count in the next.
    fn leaf_link(first: usize, count: usize) -> u32 {
        debug_assert!(first < 64 && (1..=8).contains(&count) && first + count <= 64);
        (first | count << 8) as u32
    }

    /// The slots (bit `i` for slot `primitive_base_idx + i`) of the leaf children in `leaves`
    /// (bit `c` for child `c`).
    #[inline(always)]
    fn leaf_slots(&self, mut leaves: u32) -> u64 {
        let mut slots = 0;
        while leaves != 0 {
            let link = self.child[(leaves.trailing_zeros() & 7) as usize];
            slots |= ((1 << (link >> 8)) - 1) << (link & 0xff);
            leaves &= leaves - 1;
        }
        slots
    }
}

/// A node's child-box and triangle tests, one implementation per [`Kernel`]; both give the same
/// answers bit for bit.
trait Tests {
    /// The children of `node` the ray meets in `[tmin, tmax]`: the inner ones in the walk's order
    /// for the ray's `octant` ([`octant_order`]), and the leaves by slot (bit `c` for child `c`).
    fn boxes(node: &Node, slabs: &Slabs, tmax: f32, octant: u32) -> (u32, u32);

    /// The children of `node` the ray meets in `[tmin, tmax]` by slot (bit `c` for child `c`),
    /// and where it enters each box (a lower bound, exact where a hit's box is).
    fn entries(node: &Node, slabs: &Slabs, tmax: f32) -> (u32, [f32; 8]);

    /// Tests the triangles in slots `base + i` for the set bits `i` of `mask` and calls
    /// `hit(slot, t)` for each hit in `[tmin, tmax]`, highest bit first, until it returns true;
    /// returns whether one did.
    fn triangles(bvh: &Bvh, base: u32, mask: u64, ray: &obvhs::ray::Ray, shear: &Shear, hit: impl FnMut(usize, f32) -> bool) -> bool;
}

/// One child and one triangle at a time.
struct Portable;

impl Tests for Portable {
    #[inline(always)]
    fn boxes(node: &Node, slabs: &Slabs, tmax: f32, octant: u32) -> (u32, u32) {
        split_children(node, node_portable(node, slabs, tmax).0, octant)
    }

    #[inline(always)]
    fn entries(node: &Node, slabs: &Slabs, tmax: f32) -> (u32, [f32; 8]) {
        node_portable(node, slabs, tmax)
    }

    #[inline(always)]
    fn triangles(bvh: &Bvh, base: u32, mut mask: u64, ray: &obvhs::ray::Ray, shear: &Shear, mut hit: impl FnMut(usize, f32) -> bool) -> bool {
        while mask != 0 {
            let bit = 63 - mask.leading_zeros();
            mask &= !(1 << bit);
            let slot = (base + bit) as usize;
            let t = bvh.tri(slot).intersect(ray, shear);
            if t != f32::INFINITY && hit(slot, t) {
                return true;
            }
        }
        false
    }
}

/// Eight children and eight triangles at a time; only called where the CPU has AVX2, FMA, POPCNT
/// and LZCNT.
#[cfg(target_arch = "x86_64")]
struct Avx2;

#[cfg(target_arch = "x86_64")]
impl Tests for Avx2 {
    #[inline(always)]
    fn boxes(node: &Node, slabs: &Slabs, tmax: f32, octant: u32) -> (u32, u32) {
        // SAFETY: `Avx2` runs only where `Kernel::detect` found AVX2, FMA, POPCNT and LZCNT.
        split_children(node, unsafe { node_avx2(node, slabs, tmax) }.0, octant)
    }

    #[inline(always)]
    fn entries(node: &Node, slabs: &Slabs, tmax: f32) -> (u32, [f32; 8]) {
        // SAFETY: as in `boxes`.
        let (hits, enter) = unsafe { node_avx2(node, slabs, tmax) };
        let mut entries = [0.0; 8];
        // SAFETY: eight floats into eight.
        unsafe { std::arch::x86_64::_mm256_storeu_ps(entries.as_mut_ptr(), enter) };
        (hits, entries)
    }

    #[inline(always)]
    fn triangles(bvh: &Bvh, base: u32, mask: u64, ray: &obvhs::ray::Ray, shear: &Shear, mut hit: impl FnMut(usize, f32) -> bool) -> bool {
        // The groups of eight that hold a set bit, highest first.
        let mut left = mask;
        while left != 0 {
            let k = (63 - left.leading_zeros() as usize) / LANES;
            let lanes = ((mask >> (LANES * k)) & 0xff) as u32;
            left &= !(0xff << (LANES * k));
            let first = base as usize + LANES * k;
            // SAFETY: as in `boxes`.
            let (mut hits, mut redo, mut t) = unsafe { bvh.lanes[first / LANES].intersect_avx2(lanes, ray, shear) };
            // An edge test that rounded to zero is decided again exactly, one triangle at a time.
            while redo != 0 {
                let lane = redo.trailing_zeros() as usize;
                redo &= redo - 1;
                t[lane] = bvh.tri(first + lane).intersect(ray, shear);
                hits = hits & !(1 << lane) | (u32::from(t[lane] != f32::INFINITY) << lane);
            }
            while hits != 0 {
                let lane = 31 - hits.leading_zeros() as usize;
                hits &= !(1 << lane);
                if hit(first + lane, t[lane]) {
                    return true;
                }
            }
        }
        false
    }
}

/// A walk's stack (node indices; for closest hits, with their entry distances): on the call stack
/// up to a depth few walks reach, on the heap beyond (obvhs' own overwrites its top entry there,
/// and so would skip a subtree). Left uninitialised, not zeroed, which would cost writes on every
/// ray.
struct Stack<T = u32> {
    inline: [std::mem::MaybeUninit<T>; 64],
    len: usize,
    spilled: Vec<T>,
}

impl<T: Copy> Stack<T> {
    #[inline(always)]
    fn new() -> Stack<T> {
        // SAFETY: an array of `MaybeUninit` needs no initialisation. (`[MaybeUninit::uninit(); 64]`
        // compiles to zeroing it.)
        let inline = unsafe { std::mem::MaybeUninit::<[std::mem::MaybeUninit<T>; 64]>::uninit().assume_init() };
        Stack { inline, len: 0, spilled: Vec::new() }
    }

    #[inline(always)]
    fn push(&mut self, node: T) {
        match self.inline.get_mut(self.len) {
            Some(top) => *top = std::mem::MaybeUninit::new(node),
            None => self.spilled.push(node),
        }
        self.len += 1;
    }

    #[inline(always)]
    fn pop(&mut self) -> Option<T> {
        self.len = self.len.checked_sub(1)?;
        match self.inline.get(self.len) {
            // SAFETY: entries below `len` were written by `push`.
            Some(top) => Some(unsafe { top.assume_init() }),
            None => self.spilled.pop(),
        }
    }
}

/// The closest hit so far: its t, index and tie key, and its slot in the BVH being walked.
struct Best {
    t: f32,
    index: u32,
    tie: u64,
    slot: Option<usize>,
}

/// A triangle for the watertight ray test (Woop, Benthin and Wald 2013, "Watertight
/// Ray/Triangle Intersection"): its vertices as given, and `normal_raw`.
///
/// The vertices are moved into the ray's frame ([`Shear`]): the ray becomes the origin of a 2D
/// plane, and the test for edge p→q is the 2D cross product of p and q there, computed from that
/// edge's two vertices only. A neighbour sharing the edge computes exactly the same number,
/// negated if it is wound the other way, and a zero (decided again in f64, where the products are
/// exact) counts as inside for both: a ray through a shared edge hits at least one of the
/// triangles. Around a shared vertex the tests are cross products with that vertex's one shared
/// image, accurate to its (small) distance from the ray, so their signs follow the edges'
/// angular order and one triangle of the fan holds the ray. (Triple products of the 3D vertex
/// vectors are not: they err by ~ε·|vertex − origin|², and a ray aimed at a box's corner could
/// pass between all its triangles. Möller–Trumbore, which works from one vertex and two edge
/// vectors, can miss a shared edge.)
#[derive(Clone, Copy)]
struct Tri {
    a: Vec3A,
    b: Vec3A,
    c: Vec3A,
    n: Vec3A,
}

/// A ray's frame for [`Tri`]: with z the direction's largest component (the other two axes
/// as x and y, in cyclic order), the shear x' = x − (d_x/d_z)·z, y' = y − (d_y/d_z)·z that takes
/// the direction to that axis. It depends on the ray alone, so every triangle sees a shared
/// vertex at the same place.
#[derive(Clone, Copy)]
struct Shear {
    origin: Vec3A,
    /// The axes taken as x, y and z; z that of the direction's largest component.
    axes: [usize; 3],
    /// `origin` on those axes, for the wide test.
    origin_xyz: [f32; 3],
    /// d_x / d_z and d_y / d_z.
    slope: [f32; 2],
    /// d_z.
    dz: f32,
}

impl Shear {
    fn new(ray: &obvhs::ray::Ray) -> Shear {
        let (d, m) = (ray.direction, ray.direction.abs());
        let z = if m.x >= m.y && m.x >= m.z { 0 } else if m.y >= m.z { 1 } else { 2 };
        // Swizzles, not indexing by `axes`, which compiles to a chain of branches.
        let on_axes = |v: Vec3A| match z {
            0 => v.yzx(),
            1 => v.zxy(),
            _ => v,
        };
        let (o, d) = (on_axes(ray.origin), on_axes(d));
        Shear { origin: ray.origin, axes: [(z + 1) % 3, (z + 2) % 3, z], origin_xyz: o.to_array(), slope: [d.x / d.z, d.y / d.z], dz: d.z }
    }

    /// Where `p` appears in the plane across the ray, the ray at (0, 0), and how far it lies
    /// along the direction's largest axis.
    #[inline(always)]
    fn project(&self, p: Vec3A) -> [f32; 3] {
        let q = p - self.origin;
        // A match, not an index, so the lanes are fixed at compile time (the branch goes the
        // same way for every triangle of a ray).
        let (x, y, z) = match self.axes[2] {
            0 => (q.y, q.z, q.x),
            1 => (q.z, q.x, q.y),
            _ => (q.x, q.y, q.z),
        };
        [x - self.slope[0] * z, y - self.slope[1] * z, z]
    }
}

impl Tri {
    /// A triangle no ray hits: its edge tests are NaN, so never all of one sign.
    const NEVER: Tri = Tri { a: Vec3A::NAN, b: Vec3A::NAN, c: Vec3A::NAN, n: Vec3A::NAN };

    fn new(tri: &Triangle) -> Tri {
        let [a, b, c] = tri.v.map(Vec3A::from);
        Tri::from_vertices(a, b, c)
    }

    fn from_vertices(a: Vec3A, b: Vec3A, c: Vec3A) -> Tri {
        Tri { a, b, c, n: (b - a).cross(c - a) }
    }

    /// The vertices as [`Shear::project`] places them, and the three edge tests, each
    /// proportional to the barycentric weight of the opposite vertex.
    #[inline(always)]
    fn edges(&self, shear: &Shear) -> ([[f32; 3]; 3], [f32; 3]) {
        let [a, b, c] = [self.a, self.b, self.c].map(|p| shear.project(p));
        let cross = |p: [f32; 3], q: [f32; 3]| {
            let e = p[0] * q[1] - p[1] * q[0];
            if e != 0.0 {
                e
            } else {
                // Zero may be rounding; in f64 the products of f32s are exact.
                (f64::from(p[0]) * f64::from(q[1]) - f64::from(p[1]) * f64::from(q[0])) as f32
            }
        };
        ([a, b, c], [cross(c, b), cross(a, c), cross(b, a)])
    }

    /// Distance of the hit in `[tmin, tmax]`, or `INFINITY`; two-sided.
    #[inline(always)]
    fn intersect(&self, ray: &obvhs::ray::Ray, shear: &Shear) -> f32 {
        let ([a, b, c], [u, v, w]) = self.edges(shear);
        if (u >= 0.0 && v >= 0.0 && w >= 0.0) || (u <= 0.0 && v <= 0.0 && w <= 0.0) {
            // The vertices' distances along the ray blended by the edge weights (Woop et al.),
            // not the plane's: a blend of the vertices lies within the triangle's span along
            // the ray up to a rounding the box test's slack covers, where the plane's distance
            // can fall short of the triangle's box by more at a grazing angle, so that a BVH of
            // another shape, culling that box against a hit just beyond, would answer otherwise.
            // In the triangle's plane (every weight zero): NaN, rejected below.
            let t = (u * a[2] + v * b[2] + w * c[2]) / ((u + v + w) * shear.dz);
            if t >= ray.tmin && t <= ray.tmax {
                return t;
            }
        }
        f32::INFINITY
    }

    /// Weights of `b` and `c` at the point where `ray` crosses the plane; for a hit they are
    /// ≥ 0 with a sum ≤ 1 (up to rounding), since the three edge tests share a sign.
    fn barycentrics(&self, shear: &Shear) -> (f32, f32) {
        let (_, [u, v, w]) = self.edges(shear);
        let sum = u + v + w;
        if sum == 0.0 {
            (0.0, 0.0)
        } else {
            (v / sum, w / sum)
        }
    }
}

/// [`LANES`] triangles coordinate by coordinate, `v[vertex][axis][lane]`, for testing them at
/// once with [`Tri::intersect`]'s arithmetic.
#[derive(Clone, Copy)]
#[repr(C, align(32))]
struct TriLanes {
    v: [[[f32; LANES]; 3]; 3],
}

impl TriLanes {
    /// `tris` in groups of [`LANES`] (its length a multiple of it).
    fn of(tris: &[Tri]) -> Vec<TriLanes> {
        tris.par_chunks_exact(LANES)
            .map(|group| {
                let mut v = [[[0.0; LANES]; 3]; 3];
                for (lane, tri) in group.iter().enumerate() {
                    for (vertex, p) in [tri.a, tri.b, tri.c].into_iter().enumerate() {
                        for axis in 0..3 {
                            v[vertex][axis][lane] = p[axis];
                        }
                    }
                }
                TriLanes { v }
            })
            .collect()
    }

    fn tri(&self, lane: usize) -> Tri {
        // Indexed, not `array::map`, which copies each vertex's rows first.
        let p = |vertex: usize| Vec3A::new(self.v[vertex][0][lane], self.v[vertex][1][lane], self.v[vertex][2][lane]);
        Tri::from_vertices(p(0), p(1), p(2))
    }

    /// [`Tri::intersect`] in the lanes set in `lanes`, the same operations in the same order: the
    /// lanes that hit in `[tmin, tmax]`, those where an edge test came out exactly zero (which
    /// `Tri::intersect` decides again in f64; their hit bit means nothing), and each lane's `t`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,popcnt,lzcnt")]
    fn intersect_avx2(&self, lanes: u32, ray: &obvhs::ray::Ray, shear: &Shear) -> (u32, u32, [f32; LANES]) {
        use std::arch::x86_64::*;
        let [x, y, z] = shear.axes;
        let splat = _mm256_set1_ps;
        let (ox, oy, oz) = (splat(shear.origin_xyz[0]), splat(shear.origin_xyz[1]), splat(shear.origin_xyz[2]));
        let (sx, sy) = (splat(shear.slope[0]), splat(shear.slope[1]));
        let rows = self.v.as_ptr().cast::<f32>();
        // SAFETY: `vertex` and `axis` are below 3 (`axes` is a permutation of the three), so the
        // row is one of `v`'s nine, each 32 aligned bytes (`TriLanes` is `align(32)`).
        let load = |vertex: usize, axis: usize| unsafe { _mm256_load_ps(rows.add(LANES * (3 * vertex + axis))) };
        let project = |vertex: usize| {
            let (qx, qy, qz) = (_mm256_sub_ps(load(vertex, x), ox), _mm256_sub_ps(load(vertex, y), oy), _mm256_sub_ps(load(vertex, z), oz));
            [_mm256_sub_ps(qx, _mm256_mul_ps(sx, qz)), _mm256_sub_ps(qy, _mm256_mul_ps(sy, qz)), qz]
        };
        // Not `array::map`: a closure called from there cannot inline its AVX code.
        let (a, b, c) = (project(0), project(1), project(2));
        let cross = |p: [__m256; 3], q: [__m256; 3]| _mm256_sub_ps(_mm256_mul_ps(p[0], q[1]), _mm256_mul_ps(p[1], q[0]));
        let (u, v, w) = (cross(c, b), cross(a, c), cross(b, a));
        let zero = _mm256_setzero_ps();
        let ge = |e| _mm256_cmp_ps::<_CMP_GE_OQ>(e, zero);
        let le = |e| _mm256_cmp_ps::<_CMP_LE_OQ>(e, zero);
        let inside = _mm256_or_ps(_mm256_and_ps(_mm256_and_ps(ge(u), ge(v)), ge(w)), _mm256_and_ps(_mm256_and_ps(le(u), le(v)), le(w)));
        let is_zero = |e| _mm256_cmp_ps::<_CMP_EQ_OQ>(e, zero);
        let zeros = _mm256_movemask_ps(_mm256_or_ps(_mm256_or_ps(is_zero(u), is_zero(v)), is_zero(w))) as u32 & lanes;
        // Most tests miss: skip the distance (and its division) when every lane does.
        if _mm256_movemask_ps(inside) as u32 & lanes == 0 && zeros == 0 {
            return (0, 0, [0.0; LANES]);
        }
        let sum = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(u, a[2]), _mm256_mul_ps(v, b[2])), _mm256_mul_ps(w, c[2]));
        let t = _mm256_div_ps(sum, _mm256_mul_ps(_mm256_add_ps(_mm256_add_ps(u, v), w), splat(shear.dz)));
        let in_range = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(t, splat(ray.tmin)), _mm256_cmp_ps::<_CMP_LE_OQ>(t, splat(ray.tmax)));
        let mut out = [0.0; LANES];
        // SAFETY: `out` is 8 writable floats.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), t) };
        (_mm256_movemask_ps(_mm256_and_ps(inside, in_range)) as u32 & lanes, zeros, out)
    }
}

/// The hit of `ray` on `triangle` (index `index`) alone: the test and the arithmetic
/// [`Bvh::closest_hit_with`] runs, on the same inputs, so the same bits when that triangle is the
/// closest hit.
pub(super) fn hit_on(triangle: &Triangle, index: u32, ray: &Ray) -> Option<Hit> {
    let r = to_obvhs(ray);
    let shear = Shear::new(&r);
    let tri = Tri::new(triangle);
    let t = tri.intersect(&r, &shear);
    (t != f32::INFINITY).then(|| {
        let (u, v) = tri.barycentrics(&shear);
        Hit { t, triangle: index, u, v, front: tri.n.dot(r.direction) < 0.0 }
    })
}

/// Whether `ray` meets `triangle` in `[tmin, tmax]`: the test [`Bvh::blocker_with`] runs on
/// each triangle it visits, on the same inputs.
pub(super) fn meets(triangle: &Triangle, ray: &Ray) -> bool {
    let r = to_obvhs(ray);
    Tri::new(triangle).intersect(&r, &Shear::new(&r)) <= r.tmax
}

/// How far the child-box tests widen each slab, per axis, so that they never cull a box holding
/// a triangle the triangle test would hit at that distance.
///
/// Two roundings to cover, both bounded by `m = |o| + max |b − o|` (max over the axes and every
/// box plane `b`; here bounded once per ray for every node, from the box `frame` holding every
/// child box, [`frame`]): a child plane's distance `fma(b, inv, −o·inv ∓ slack)` is off by at
/// most 2ε·m·|inv| (the reciprocal, the product, the shift and the fused multiply-add each round
/// by ε/2 of a term within m·|inv|); and the triangle test's distance, a blend of its vertices'
/// (all within `m` of the origin: the boxes cover every triangle) by weights of one sign, is off
/// by at most a few ε·m·√3 from a point of the triangle, where the ray passes within as much of
/// it. 16ε·m·|inv| covers both with room, and |inv| ≥ 1. Without it, a ray leaving a tight box
/// exactly through an edge (where two faces' distances are equal) can compute `enter > leave`
/// and miss the triangle on that edge.
#[inline(always)]
fn slab_slack(frame: &[Vec3A; 2], ray: &obvhs::ray::Ray) -> Vec3A {
    let [lo, hi] = *frame;
    let m = ((lo - ray.origin).abs().max((hi - ray.origin).abs()) + ray.origin.abs()).max_element();
    ray.inv_direction.abs() * (m * 16.0 * f32::EPSILON)
}

/// The box holding every child box.
fn frame(nodes: &[Node]) -> [Vec3A; 2] {
    // The root's: a child box holds its children's boxes (each is the bounds of what it holds).
    // Empty children's inverted boxes move neither bound.
    nodes.first().map_or([Vec3A::INFINITY, Vec3A::NEG_INFINITY], |root| {
        (0..8).map(|c| root.child_box(c)).fold([Vec3A::INFINITY, Vec3A::NEG_INFINITY], |[lo, hi], [a, b]| [lo.min(a), hi.max(b)])
    })
}

/// A ray's slabs for the child-box tests, the same for every node: a plane `b`'s entry and exit
/// distances are `b·inv + near_shift` and `b·inv + far_shift` (the shifts `−o·inv` ∓ [`slab_slack`]).
#[derive(Clone, Copy)]
struct Slabs {
    inv: Vec3A,
    near_shift: Vec3A,
    far_shift: Vec3A,
    /// Per axis, where in a [`Node`] (in floats, [`Node::row`]) the planes entered first and left
    /// last lie: `hi` first where the direction is negative. Offsets, so that the AVX2 box test
    /// loads them without a branch.
    near_row: [usize; 3],
    far_row: [usize; 3],
    tmin: f32,
}

impl Slabs {
    fn new(frame: &[Vec3A; 2], ray: &obvhs::ray::Ray) -> Slabs {
        let slack = slab_slack(frame, ray);
        let shift = -ray.origin * ray.inv_direction;
        let d = ray.direction;
        let negative = [d.x < 0.0, d.y < 0.0, d.z < 0.0];
        let row = |axis: usize, hi: bool| (if hi { Node::HI } else { Node::LO }) + 8 * axis;
        Slabs {
            inv: ray.inv_direction,
            near_shift: shift - slack,
            far_shift: shift + slack,
            near_row: std::array::from_fn(|axis| row(axis, negative[axis])),
            far_row: std::array::from_fn(|axis| row(axis, !negative[axis])),
            tmin: ray.tmin,
        }
    }
}

/// Child-box test of one node, one child at a time: each slab widened by [`slab_slack`] and
/// entered at `tmin` (≥ 0) where obvhs enters at its own epsilon, so a box closer than that is
/// not skipped; boxes beyond `tmax` are culled. Bit `c` is set for a hit child `c`; beside the
/// bits, where the ray enters each box (no later than it truly does, the slabs being widened).
fn node_portable(node: &Node, slabs: &Slabs, tmax: f32) -> (u32, [f32; 8]) {
    let mut hits = 0;
    let mut entries = [0.0; 8];
    for (child, entry) in entries.iter_mut().enumerate() {
        let (mut enter, mut leave) = (slabs.tmin, tmax);
        for axis in 0..3 {
            let (near, far) = (node.row(slabs.near_row[axis])[child], node.row(slabs.far_row[axis])[child]);
            // Not fused, as `node_avx2` is (software `fma` where the CPU has none is slow): one
            // rounding more, within the slack's room; both tests are conservative, so they give
            // the same answers.
            enter = enter.max(near * slabs.inv[axis] + slabs.near_shift[axis]);
            leave = leave.min(far * slabs.inv[axis] + slabs.far_shift[axis]);
        }
        hits |= u32::from(enter <= leave) << child;
        *entry = enter;
    }
    (hits, entries)
}

/// The hit children `hits` (bit `c` for child `c`) as [`Tests::boxes`] gives them.
#[inline(always)]
fn split_children(node: &Node, hits: u32, octant: u32) -> (u32, u32) {
    let inner = hits & u32::from(node.imask);
    (octant_order(octant, inner), hits & !inner)
}

/// `OCTANT_ORDER[octant][hits]`: the hit children's bits `hits` (bit `c` for child slot `c`) at
/// their places in the walk's order for a ray of that octant, bit `c ^ octant`, highest first:
/// where obvhs' child encoding puts an inner child (its `child_meta` is `24 + c`, xor-ed with
/// the octant), the order its build sorted the children for.
static OCTANT_ORDER: [[u8; 256]; 8] = {
    let mut table = [[0; 256]; 8];
    let mut octant = 0;
    while octant < 8 {
        let mut hits = 0;
        while hits < 256 {
            let mut c = 0;
            while c < 8 {
                if hits & (1 << c) != 0 {
                    table[octant][hits] |= 1 << (c ^ octant);
                }
                c += 1;
            }
            hits += 1;
        }
        octant += 1;
    }
    table
};

/// The hit inner children `hits` (bit `c` for slot `c`) in the walk's order ([`OCTANT_ORDER`]).
#[inline(always)]
fn octant_order(octant: u32, hits: u32) -> u32 {
    u32::from(OCTANT_ORDER[(octant & 7) as usize][(hits & 0xff) as usize])
}

/// [`node_portable`] for 8 children at once, each plane's distance in one fused multiply-add.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,popcnt,lzcnt")]
fn node_avx2(node: &Node, slabs: &Slabs, tmax: f32) -> (u32, std::arch::x86_64::__m256) {
    use std::arch::x86_64::*;
    let planes = (node as *const Node).cast::<f32>();
    // SAFETY: the rows are `Node::LO` or `Node::HI` plus 8 × axis, each 32 aligned bytes inside
    // the node (`Node` is `align(32)`).
    let load = |row: usize| unsafe { _mm256_load_ps(planes.add(row)) };
    let slab = |axis: usize| {
        let inv = _mm256_set1_ps(slabs.inv[axis]);
        let near = _mm256_fmadd_ps(load(slabs.near_row[axis]), inv, _mm256_set1_ps(slabs.near_shift[axis]));
        (near, _mm256_fmadd_ps(load(slabs.far_row[axis]), inv, _mm256_set1_ps(slabs.far_shift[axis])))
    };
    let ((nx, fx), (ny, fy), (nz, fz)) = (slab(0), slab(1), slab(2));
    // Pairwise, not in a chain: the walk waits on this (max and min are exact, so the order
    // does not change the result).
    let enter = _mm256_max_ps(_mm256_max_ps(_mm256_set1_ps(slabs.tmin), nx), _mm256_max_ps(ny, nz));
    let leave = _mm256_min_ps(_mm256_min_ps(_mm256_set1_ps(tmax), fx), _mm256_min_ps(fy, fz));
    (_mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(enter, leave)) as u32, enter)
}

/// obvhs' `Ray::new` clamps each reciprocal direction to ±1/f32::EPSILON (8.4e6) and takes the
/// sign of −0.0 as negative while its box test takes −0.0 as positive. The first makes a ray
/// parallel to an axis leave a box too early when its origin is within ~t/8.4e6 of the box's
/// face; the second makes a ray with a −0.0 component miss every box. We clamp to ±1e20
/// instead (still finite: the box test computes `q·(extent/d) + (p − o)/d`, and ∞ − ∞ there
/// would be NaN) and give −0.0 the positive sign.
fn to_obvhs(ray: &Ray) -> obvhs::ray::Ray {
    let dir = Vec3A::from(ray.dir);
    // In lanes, one division for the three.
    let clamped = Vec3A::select(dir.cmplt(Vec3A::ZERO), Vec3A::splat(-1e20), Vec3A::splat(1e20));
    obvhs::ray::Ray {
        origin: ray.origin.into(),
        direction: dir,
        inv_direction: Vec3A::select(dir.abs().cmpgt(Vec3A::splat(1e-20)), Vec3A::ONE / dir, clamped),
        tmin: ray.tmin.max(0.0),
        // Finite, so that a t of ∞ (ray parallel to a triangle) is never within range.
        tmax: ray.tmax.min(f32::MAX),
    }
}

#[cfg(test)]
#[path = "../../tests/util/heightfield.rs"]
mod heightfield;

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{vec3, Vec3};
    use obvhs::cwbvh::{builder::build_cwbvh_from_tris, CwBvh};

    fn quad(a: Vec3, b: Vec3, c: Vec3, d: Vec3) -> [Triangle; 2] {
        [Triangle { v: [a, b, c], material: 0 }, Triangle { v: [a, c, d], material: 0 }]
    }

    fn all(tris: &[Triangle]) -> Vec<u32> {
        (0..tris.len() as u32).collect()
    }

    fn build(tris: &[Triangle], kernel: Kernel) -> Bvh {
        Bvh::build_with(tris, &all(tris), kernel, BuildPreset::default())
    }

    /// Every kernel this CPU can run.
    fn kernels() -> Vec<Kernel> {
        let mut k = vec![Kernel::Portable];
        if Kernel::detect() != Kernel::Portable {
            k.push(Kernel::detect());
        } else {
            eprintln!("SKIP: no AVX2 on this CPU, only the portable kernel is tested");
        }
        k
    }

    /// Uniform numbers in [0, 1) from `seed` (a linear congruential generator: no dependency).
    fn uniform(seed: u32) -> impl FnMut() -> f32 {
        let mut s = seed;
        move || {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as f32 / (1 << 24) as f32
        }
    }

    /// The box of `tris`' vertices.
    fn bounds(tris: &[Triangle]) -> (Vec3, Vec3) {
        tris.iter().flat_map(|t| t.v).fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| (lo.min(p), hi.max(p)))
    }

    /// Small random triangles in a 20 m box, fixed seed.
    fn soup(n: usize, seed: u32) -> Vec<Triangle> {
        let mut rnd = uniform(seed);
        (0..n)
            .map(|_| {
                let [p, a, b] = [(); 3].map(|_| vec3(rnd(), rnd(), rnd()));
                let p = p * 20.0;
                Triangle { v: [p, p + a - 0.5, p + b - 0.5], material: 0 }
            })
            .collect()
    }

    /// A wall at x = 10 whose box top is exactly y = 1: obvhs' `Ray::new` gives an axis-parallel
    /// ray at y = 1 − 1e-6 a reciprocal of 8.4e6, so it "leaves" the box at t ≈ 8.4 < 10.
    #[test]
    fn axis_parallel_ray_just_inside_a_box_face_hits() {
        let wall = quad(vec3(10., 0., -1.), vec3(10., 0., 1.), vec3(10., 1., 1.), vec3(10., 1., -1.));
        for kernel in kernels() {
            let bvh = build(&wall, kernel);
            let ray = Ray::new(vec3(0.0, 1.0 - 1e-6, 0.0), vec3(1.0, 0.0, 0.0));
            assert_eq!(bvh.closest_hit(&ray).map(|h| h.t), Some(10.0), "{kernel:?}");
            assert!(bvh.blocker(&ray).is_some(), "{kernel:?}");
        }
    }

    /// A direction with a −0.0 component (e.g. from negating (0, 1, 0)) must trace like +0.0.
    #[test]
    fn negative_zero_direction_hits() {
        let floor = quad(vec3(-1., 0., -1.), vec3(-1., 0., 1.), vec3(1., 0., 1.), vec3(1., 0., -1.));
        for kernel in kernels() {
            let bvh = build(&floor, kernel);
            for dir in [vec3(-0.0, -1.0, 0.0), vec3(0.0, -1.0, -0.0), vec3(-0.0, -1.0, -0.0)] {
                let ray = Ray::new(vec3(0.25, 2.0, 0.5), dir);
                assert_eq!(bvh.closest_hit(&ray).map(|h| h.t), Some(2.0), "{kernel:?} {dir}");
                assert!(bvh.blocker(&ray).is_some(), "{kernel:?} {dir}");
            }
        }
    }

    /// A fan of triangles around a vertex and a strip sharing edges, hit exactly on the shared
    /// vertex and edges from both sides: Möller–Trumbore misses some of these.
    #[test]
    fn shared_edges_and_vertices_are_watertight() {
        let centre = vec3(0.3, 0.0, 0.7);
        let mut tris = Vec::new();
        let ring: Vec<Vec3> = (0..7)
            .map(|k| {
                let a = k as f32 / 7.0 * std::f32::consts::TAU;
                centre + vec3(a.cos(), 0.0, a.sin()) * (1.0 + 0.3 * k as f32 / 7.0)
            })
            .collect();
        for k in 0..7 {
            tris.push(Triangle { v: [centre, ring[(k + 1) % 7], ring[k]], material: 0 });
        }
        let mut targets = vec![centre];
        targets.extend((0..7).map(|k| (centre + ring[k]) * 0.5));
        targets.extend((0..7).map(|k| centre + (ring[k] - centre) * 0.1));
        for kernel in kernels() {
            let bvh = build(&tris, kernel);
            for &p in &targets {
                for (o, d) in [(p + Vec3::Y, -Vec3::Y), (p - Vec3::Y, Vec3::Y)] {
                    let ray = Ray::new(o, d);
                    assert!(bvh.closest_hit(&ray).is_some(), "{kernel:?} {ray:?}");
                    assert!(bvh.blocker(&ray).is_some(), "{kernel:?} {ray:?}");
                }
            }
        }
    }

    /// A box's 12 triangles, wound outward.
    fn cube(min: Vec3, max: Vec3) -> Vec<Triangle> {
        let corner = |i: usize| vec3([min.x, max.x][i & 1], [min.y, max.y][(i >> 1) & 1], [min.z, max.z][(i >> 2) & 1]);
        let faces = [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]];
        faces.iter().flat_map(|f: &[usize; 4]| quad(corner(f[0]), corner(f[1]), corner(f[2]), corner(f[3]))).collect()
    }

    /// A ray from inside a block leaving it exactly through an edge (found by
    /// `tests/stability`): the hit lies on the edge of a child box as tight as the block, where
    /// the slab distances of the two faces meeting there round to `enter > leave`.
    #[test]
    fn a_ray_leaving_a_box_exactly_through_its_edge_is_not_culled() {
        let mut tris = cube(Vec3::splat(-2.25), Vec3::splat(2.25));
        let block = cube(vec3(-0.5, -2.25, -0.5), vec3(0.5, -1.0, 0.5));
        tris.extend(block.iter().chain(&block).copied());
        let ray = Ray { tmax: 1.0, ..Ray::new(vec3(0.28507128, -2.1968923, -0.09375), vec3(0.42985743, 0.3937846, -0.8125)) };
        // Every triangle alone, and the tie rule over those hit: smallest (t, key, index).
        let brute = (0..tris.len() as u32)
            .filter_map(|i| build(&tris[i as usize..=i as usize], Kernel::Portable).closest_hit(&ray).map(|h| (h.t.to_bits(), super::super::tie_key(&tris[i as usize].v), i)))
            .min();
        assert!(brute.is_some(), "the ray hits the block's edge");
        for kernel in kernels() {
            let bvh = build(&tris, kernel);
            assert_eq!(bvh.closest_hit(&ray).map(|h| h.triangle), brute.map(|b| b.2), "{kernel:?}");
            assert!(bvh.blocker(&ray).is_some(), "{kernel:?}");
        }
    }

    /// Rays from inside a closed box aimed at its corners, where three faces and up to six
    /// triangles meet (found by `tests/stability`): the direction, rounded to f32, passes within
    /// ~1e-7 of the corner, where edge tests computed from the 3D vertex vectors lose their sign.
    #[test]
    fn rays_at_the_corners_of_a_closed_box_never_escape() {
        let h = 2.25;
        let tris = cube(Vec3::splat(-h), Vec3::splat(h));
        let corners: Vec<Vec3> = (0..8).map(|i| vec3([-h, h][i & 1], [-h, h][(i >> 1) & 1], [-h, h][(i >> 2) & 1])).collect();
        let mut next = uniform(5);
        let mut rnd = move || next() - 0.5;
        for kernel in kernels() {
            let bvh = build(&tris, kernel);
            for _ in 0..2000 {
                let origin = vec3(rnd(), rnd(), rnd()) * 4.0;
                for &corner in &corners {
                    let ray = Ray::new(origin, (corner - origin).normalize());
                    let hit = bvh.closest_hit(&ray);
                    assert!(hit.is_some_and(|h| (h.t - (corner - origin).length()).abs() < 1e-4), "{kernel:?} {ray:?}: {hit:?}");
                    assert!(bvh.blocker(&ray).is_some(), "{kernel:?} {ray:?}");
                }
            }
        }
    }

    #[test]
    fn occlusion_finds_the_far_blocker_first() {
        // Two walls of 800 triangles each across z, 2 wide and 10 apart: the tree keeps them in
        // separate subtrees, and a walk back to front meets the far one first. (The walk's order
        // is obvhs' octant order, which sorts children along the octant's diagonal: walls much
        // wider than their distance would be ordered by where they lie across the ray.)
        let wall = |z: f32| -> Vec<Triangle> {
            (0..400)
                .flat_map(|k| {
                    let (x, y) = ((k % 20) as f32 * 0.1, (k / 20) as f32 * 0.1);
                    quad(vec3(x, y, z), vec3(x + 0.1, y, z), vec3(x + 0.1, y + 0.1, z), vec3(x, y + 0.1, z))
                })
                .collect()
        };
        let tris = [wall(0.0), wall(10.0)].concat();
        for kernel in kernels() {
            let bvh = build(&tris, kernel);
            for (origin, direction, far) in [(vec3(0.33, 0.76, -5.0), Vec3::Z, 10.0), (vec3(1.27, 0.42, 15.0), -Vec3::Z, 0.0)] {
                let ray = Ray::new(origin, direction);
                let (_, index) = bvh.blocker(&ray).expect("both walls block it");
                assert_eq!(tris[index as usize].v[0].z, far, "{kernel:?} {ray:?}: the blocker found first is the far wall's");
                let nearest = bvh.closest_hit(&ray).expect("a closest hit");
                assert_ne!(tris[nearest.triangle as usize].v[0].z, far, "{kernel:?}: the closest hit is the near wall's");
            }
        }
    }

    #[test]
    fn kernels_agree_bitwise() {
        let tris = soup(3000, 7);
        let bvhs: Vec<Bvh> = kernels().into_iter().map(|k| build(&tris, k)).collect();
        let mut next = uniform(99);
        let mut rnd = move || next() - 0.5;
        for _ in 0..5000 {
            let o = vec3(rnd(), rnd(), rnd()) * 24.0 + 10.0;
            let d = vec3(rnd(), rnd(), rnd()).normalize_or(Vec3::X);
            let ray = Ray { tmax: rnd() * 40.0 + 20.0, ..Ray::new(o, d) };
            let key = |h: Option<Hit>| {
                h.map(|h| (h.t.to_bits(), h.triangle, h.u.to_bits(), h.v.to_bits(), h.front))
            };
            let blocker = |bvh: &Bvh| bvh.blocker(&ray).map(|(t, i)| (t.to_bits(), i));
            let first = (key(bvhs[0].closest_hit(&ray)), blocker(&bvhs[0]));
            for bvh in &bvhs[1..] {
                assert_eq!((key(bvh.closest_hit(&ray)), blocker(bvh)), first, "{ray:?}");
            }
            // Any hit exists exactly when a closest one does, and lies at or beyond it, on a
            // triangle that the ray meets on its own.
            match (bvhs[0].closest_hit(&ray), bvhs[0].blocker(&ray)) {
                (Some(hit), Some((t, i))) => {
                    assert!(hit.t <= t && t <= ray.tmax, "{ray:?}: closest {} blocker {t}", hit.t);
                    assert!(meets(&tris[i as usize], &ray), "{ray:?}: blocker {i}");
                }
                (None, None) => {}
                other => panic!("{ray:?}: {other:?}"),
            }
        }
    }

    /// The AVX2 traversal against the portable one on every ray of a bake-like workload on real
    /// scenes (`../shared/scenes`): rays from points spread through each scene in all
    /// directions, and shadow rays between their hits, closest hit and blocker bit for bit.
    #[test]
    fn kernels_agree_bitwise_on_real_scenes() {
        if Kernel::detect() == Kernel::Portable {
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "SKIP kernels_agree_bitwise_on_real_scenes: no AVX2");
            return;
        }
        let mut rnd = uniform(3);
        for (scene, tris) in real_scenes("kernels_agree_bitwise_on_real_scenes") {
            let [portable, avx2] = [Kernel::Portable, Kernel::detect()].map(|k| build(&tris, k));
            let (lo, hi) = bounds(&tris);
            let mut hits = Vec::new();
            let (mut n_rays, mut n_hits) = (0, 0);
            let mut check = |ray: &Ray| {
                let key = |bvh: &Bvh| (bvh.closest_hit(ray).map(|h| (h.t.to_bits(), h.triangle, h.u.to_bits(), h.v.to_bits(), h.front)), bvh.blocker(ray).map(|(t, i)| (t.to_bits(), i)));
                let answer = key(&portable);
                assert_eq!(key(&avx2), answer, "{scene}: {ray:?}");
                n_rays += 1;
                n_hits += usize::from(answer.0.is_some());
                answer.0.map(|(t, ..)| ray.at(f32::from_bits(t)))
            };
            for _ in 0..500 {
                let origin = lo + (hi - lo) * Vec3::new(rnd(), rnd(), rnd());
                for _ in 0..40 {
                    let dir = (Vec3::new(rnd(), rnd(), rnd()) - 0.5).normalize_or(Vec3::Y);
                    hits.extend(check(&Ray::new(origin, dir)));
                }
            }
            for pair in hits.chunks_exact(2) {
                if let Some(ray) = Ray::segment(pair[0], pair[1], 1e-4) {
                    check(&ray);
                }
            }
            assert!(n_hits > n_rays / 4, "{scene}: {n_hits} of {n_rays} rays hit: the rays should mostly meet the scene");
        }
    }

    /// The closest-hit walk's answer, whatever order it visits in (nearest child first, culling
    /// at the stack), is the smallest `(t, tie key, index)` over every triangle slot tested
    /// alone with the same test, on real scenes, for both kernels.
    #[test]
    fn closest_hits_are_the_least_key_over_every_triangle() {
        let mut rnd = uniform(11);
        for (scene, tris) in real_scenes("closest_hits_are_the_least_key_over_every_triangle") {
            let (lo, hi) = bounds(&tris);
            let rays: Vec<Ray> = (0..60).map(|_| Ray::new(lo + (hi - lo) * Vec3::new(rnd(), rnd(), rnd()), (Vec3::new(rnd(), rnd(), rnd()) - 0.5).normalize_or(Vec3::Y))).collect();
            for kernel in kernels() {
                let bvh = build(&tris, kernel);
                let mut hits = 0;
                for ray in &rays {
                    let r = to_obvhs(ray);
                    let shear = Shear::new(&r);
                    let brute = (0..bvh.index.len())
                        .filter(|&slot| bvh.index[slot] != u32::MAX)
                        .map(|slot| (bvh.tri(slot).intersect(&r, &shear), slot))
                        .filter(|&(t, _)| t != f32::INFINITY)
                        .min_by(|a, b| a.0.total_cmp(&b.0).then((bvh.tie[a.1], bvh.index[a.1]).cmp(&(bvh.tie[b.1], bvh.index[b.1]))));
                    let walked = bvh.closest_hit(ray).map(|h| (h.t.to_bits(), h.triangle));
                    assert_eq!(walked, brute.map(|(t, slot)| (t.to_bits(), bvh.index[slot])), "{scene} {kernel:?}: {ray:?}");
                    hits += usize::from(walked.is_some());
                }
                assert!(hits > rays.len() / 4, "{scene}: {hits} of {} rays hit", rays.len());
            }
        }
    }

    /// The exact bounds of the triangles under child `c` of node `n`; notes where a child box
    /// misses them, or (where `tight`) is larger.
    fn subtree_box(bvh: &Bvh, n: usize, c: usize, tight: bool, bad: &mut Vec<String>) -> (glam::DVec3, glam::DVec3) {
        let node = &bvh.nodes[n];
        let (mut lo, mut hi) = (glam::DVec3::INFINITY, glam::DVec3::NEG_INFINITY);
        if node.imask & (1 << c) == 0 {
            let slots = node.leaf_slots(1 << c);
            for bit in (0..64).filter(|&b| slots & (1 << b) != 0) {
                let t = bvh.tri(node.primitive_base_idx as usize + bit);
                for v in [t.a, t.b, t.c] {
                    lo = lo.min(v.as_dvec3());
                    hi = hi.max(v.as_dvec3());
                }
            }
        } else {
            let child = node.child[c] as usize;
            for k in 0..8 {
                if bvh.nodes[child].child_box(k)[0].x != f32::MAX {
                    let (a, b) = subtree_box(bvh, child, k, tight, bad);
                    lo = lo.min(a);
                    hi = hi.max(b);
                }
            }
        }
        let [b_lo, b_hi] = node.child_box(c).map(Vec3A::as_dvec3);
        if b_lo.cmpgt(lo).any() || b_hi.cmplt(hi).any() || (tight && (b_lo != lo || b_hi != hi)) {
            bad.push(format!("node {n} child {c}: box {b_lo}..{b_hi} exact {lo}..{hi}"));
        }
        (lo, hi)
    }

    /// The tracer bench's four scenes from `../shared/scenes` (a level, an interior of large
    /// axis-aligned walls, a city of small detail, a furnished room), or none, with a message
    /// that `test` skips them, where that folder is absent.
    fn real_scenes(test: &str) -> Vec<(String, Vec<Triangle>)> {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes");
        if !root.is_dir() {
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "SKIP {test} on real scenes: {} is absent", root.display());
            return Vec::new();
        }
        ["godot_zdm2/zdm2.glb", "sauerbraten_pandora/pandora.glb", "littlest_tokyo/LittlestTokyo_untextured.glb", "godot_room/room.glb"]
            .into_iter()
            .map(|scene| (scene.to_string(), crate::scene::gltf::load(&root.join(scene), 1.0).unwrap().triangles))
            .collect()
    }

    /// Every child box holds all of its triangles, for every preset, and is their bounds where
    /// no triangle is split, on a heightfield whose vertices sit on obvhs' grid lines: the box
    /// test's slack has only its own rounding to cover.
    #[test]
    fn child_boxes_hold_their_triangles() {
        let tris: Vec<Triangle> = super::heightfield::heightfield().into_iter().map(|v| Triangle { v, material: 0 }).collect();
        for preset in BuildPreset::ALL {
            let bvh = Bvh::build_with(&tris, &all(&tris), Kernel::Portable, preset);
            let mut bad = Vec::new();
            for c in (0..8).filter(|&c| bvh.nodes[0].child_box(c)[0].x != f32::MAX) {
                subtree_box(&bvh, 0, c, !build_params(preset).pre_split, &mut bad);
            }
            assert!(bad.is_empty(), "{preset:?}: {} boxes are not their triangles' bounds, {:?}", bad.len(), &bad[..bad.len().min(3)]);
            let [lo, hi] = bvh.frame;
            let outside = bvh.nodes.iter().flat_map(|n| (0..8).map(|c| n.child_box(c))).filter(|[a, b]| a.x <= b.x && (a.cmplt(lo).any() || b.cmpgt(hi).any()));
            assert_eq!(outside.count(), 0, "{preset:?}: child boxes outside the frame");
        }
    }

    /// obvhs' own collapse of the same binary BVH.
    fn obvhs_cwbvh(tris: &[Triangle], preset: BuildPreset) -> CwBvh {
        let input: Vec<obvhs::triangle::Triangle> = tris.iter().map(|t| {
            let [v0, v1, v2] = t.v.map(Vec3A::from);
            obvhs::triangle::Triangle { v0, v1, v2 }
        }).collect();
        build_cwbvh_from_tris(&input, build_params(preset), &mut Default::default())
    }

    /// Our collapse with obvhs' leaves gives obvhs' tree: the same nodes in the same order, the
    /// same links, and the same triangles in each leaf, in order; for every preset on a soup and
    /// a heightfield, and for the default one on the real scenes present.
    #[test]
    fn the_collapse_is_obvhs_own() {
        let heightfield: Vec<Triangle> = super::heightfield::heightfield().into_iter().map(|v| Triangle { v, material: 0 }).collect();
        let mut cases: Vec<(String, Vec<Triangle>, Vec<BuildPreset>)> =
            vec![("soup".into(), soup(3000, 7), BuildPreset::ALL.to_vec()), ("heightfield".into(), heightfield, BuildPreset::ALL.to_vec())];
        for (name, tris) in real_scenes("the_collapse_is_obvhs_own") {
            cases.push((name, tris, vec![BuildPreset::default()]));
        }
        for (name, tris, presets) in &cases {
            for &preset in presets {
                let params = build_params(preset);
                let ours = Bvh::collapsed(tris, &all(tris), &params, Leaves::OBVHS.capped(params.max_prims_per_leaf), Kernel::Portable);
                let theirs = obvhs_cwbvh(tris, preset);
                assert_eq!(ours.nodes.len(), theirs.nodes.len(), "{name} {preset:?}: node count");
                for (n, (a, b)) in ours.nodes.iter().zip(&theirs.nodes).enumerate() {
                    assert_eq!(a.imask, b.imask, "{name} {preset:?}: node {n}'s inner children");
                    for c in 0..8 {
                        let at = format!("{name} {preset:?}: node {n} child {c}");
                        if b.is_child_empty(c) {
                            assert_eq!((a.child[c], a.child_box(c)), (0, Node::EMPTY.child_box(c)), "{at} is empty");
                        } else if b.is_leaf(c) {
                            let (start, count) = b.child_primitives(c);
                            let mine: Vec<u32> = (0..64).filter(|&k| a.leaf_slots(1 << c) & (1 << k) != 0).map(|k| ours.index[a.primitive_base_idx as usize + k]).collect();
                            assert_eq!(mine, theirs.primitive_indices[start as usize..(start + count) as usize], "{at}'s triangles");
                        } else {
                            assert_eq!(a.child[c], b.child_node_index(c), "{at}'s link");
                        }
                    }
                }
            }
        }
    }

    /// The walk's octant is obvhs' (which orders each node's children by it), for every sign
    /// and for −0.0.
    #[test]
    fn the_walk_octant_is_obvhs_own() {
        let soup = soup(10, 3);
        let cwbvh = obvhs_cwbvh(&soup, BuildPreset::default());
        for x in [-1.0, -0.0, 0.0, 1.0] {
            for y in [-1.0, -0.0, 0.0, 1.0] {
                for z in [-1.0, -0.0, 0.0, 1.0] {
                    let d = Vec3A::new(x, y, z);
                    assert_eq!(octant(d), cwbvh.new_traversal(d).oct_inv4 & 7, "{d}");
                }
            }
        }
    }

    /// Deeper than its inline part, the walk's stack spills to the heap and gives every node
    /// back, last in first out (obvhs' stack would overwrite its top).
    #[test]
    fn the_walk_stack_keeps_every_node_past_its_inline_depth() {
        let mut stack = Stack::new();
        for i in 0..200 {
            stack.push(3 * i);
        }
        for i in (0..200).rev() {
            assert_eq!(stack.pop(), Some(3 * i));
        }
        assert_eq!(stack.pop(), None);
    }

    /// obvhs' build is deterministic and the same on 1 and 2 threads (also checked once by hand
    /// on 567k triangles, past all of obvhs' parallel thresholds), so the BVH, not just the
    /// answers, is reproducible; the answers do not depend on the BVH anyway, see the module doc.
    #[test]
    fn build_is_deterministic() {
        let tris = soup(5000, 1);
        let on = |threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| [(); 2].map(|_| build(&tris, Kernel::Portable)))
        };
        let (one, two) = (on(1), on(2));
        for [a, b] in [&one, &two] {
            assert!(a.nodes == b.nodes && a.index == b.index);
        }
        assert!(one[0].nodes == two[0].nodes && one[0].index == two[0].index, "1 vs 2 threads");
    }
}
