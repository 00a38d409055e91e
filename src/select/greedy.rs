//! Error-driven decimation (after Vardis et al. 2021), made scalable by keeping every step local.
//!
//! Start from all candidates; repeatedly remove the probe whose removal raises the error least,
//! until the budget or the error limit is reached. Hull anchors are never candidates, so the hull
//! never changes, and every EP stays interpolated (or projected onto the same hull).
//!
//! # Why a removal can be scored locally
//! Removing probe `p` from a Delaunay tetrahedralization changes only `p`'s star: the new
//! tetrahedra fill exactly the union of `p`'s tetrahedra, and each of them is a tetrahedron of
//! Del(link(p)), the tetrahedralization of `p`'s neighbours alone (its circumsphere is empty of all
//! other points, so of the neighbours too; the tetrahedralization's symbolic perturbation depends
//! only on the points' lexicographic order, so ties are broken alike). An EP's light depends only
//! on the probes it blends with non-zero weight; it changes when `p` is removed only if `p` is one
//! of them, and then it lies in `p`'s star (or projects onto `p`'s hull faces, which lie in
//! conv(link(p)) since the hull is unchanged), where locating it in Del(link(p)) gives its new
//! weights exactly. So a candidate's cost is: tetrahedralize its ~15–30 neighbours, relocate the EPs
//! that blend it, and sum their change in loss. A candidate no EP blends costs exactly nothing,
//! which needs only that its neighbours can be tetrahedralized, not the tetrahedralization.
//!
//! # The queue
//! A binary heap of (cost, probe), with lazy deletion: a removal changes the stars of exactly the
//! removed probe's neighbours, whose costs are recomputed at once (in parallel) and pushed with a
//! new version; entries of an older version are skipped when popped. The result is exactly the
//! greedy order (equal costs to the more crowded probe, then to the lower index: [`Cost`]), as
//! [`Evaluation::Global`], which re-tetrahedralizes everything for every candidate, confirms on
//! small cases.
//!
//! # Rounds
//! [`Schedule::Rounds`] removes many probes between rescorings: the cheapest fraction of the
//! removable ones, skipping any that shares a tetrahedron with one already taken. Two such probes
//! have disjoint stars and disjoint EPs, and removing one leaves the other's star and EPs as they
//! were (the filling uses only the removed probe's neighbours), so every cost in a round is exact
//! when its removal happens and the recorded errors are true. For the same reason a round's
//! removals are worked out (each one's filling and relocated EPs) in one parallel pass against
//! the state before the round, then applied in order; its rescoring is one parallel pass over
//! the union of the changed stars instead of one small pass per removal.
//!
//! # Rounds by a stand-in cost
//! [`Schedule::StandInRounds`] scores most of a decimation without tetrahedralizing anything: a
//! probe's stand-in cost is the change in loss at its EPs if they kept their weights and the
//! probe's light were what its Delaunay neighbours predict at its place ([`State::stand_in_cost`]).
//! Its removals are still exact (the mesh, the EPs' weights and the recorded errors are true);
//! only the choice is approximate, so greedy itself makes the last, most consequential removals,
//! from a multiple of the budget down (models/README.md measures both parts).

use super::decimation::{Decimation, Removal, Stop};
use super::objective::Objective;
use crate::pipeline::Progress;
use crate::tetra::{orient_sign, LocateHint, TetraError, Tetrahedralization, Weights};
use glam::{DMat4, DVec4, Vec3};
use rayon::prelude::*;
use std::cmp::{Ordering, Reverse};
use std::collections::{BinaryHeap, HashMap};

/// How a candidate's cost is computed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Evaluation {
    /// From the tetrahedralization of its neighbours and the EPs it affects.
    #[default]
    Local,
    /// From the tetrahedralization of every other probe and every EP: the definition, for tests.
    Global,
}

/// Which removals happen before the costs they change are recomputed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Schedule {
    /// One removal at a time, always the cheapest: greedy's definition.
    Sequential,
    /// Rounds: each removes the cheapest of the removable probes, up to this fraction of them,
    /// never two Delaunay neighbours, then rescores every probe whose star changed, in parallel.
    /// Probes that share no tetrahedron share no EP and neither changes the other's star, so a
    /// round's costs stay exact as it goes; what rounds give up is only greedy's re-ranking.
    Rounds { fraction: f64 },
    /// Rounds as above, drawn by a stand-in cost that needs no tetrahedralization while more than
    /// `exact_from` × the budget remain; from there, greedy (sequential and exact). Without a
    /// budget, greedy throughout.
    StandInRounds { fraction: f64, exact_from: f64 },
}

impl Schedule {
    /// What `self` does with `count` probes left, stopping at `budget`.
    fn at(self, count: usize, budget: Option<usize>) -> Schedule {
        match self {
            Schedule::StandInRounds { exact_from, .. } if budget.is_none_or(|b| count as f64 <= exact_from * b as f64) => Schedule::Sequential,
            schedule => schedule,
        }
    }
}

/// Decimates `positions` (probes carrying the SH `objective` was built with), never removing those
/// flagged in `anchors`. Fails only if the positions cannot be tetrahedralized at all. Stops
/// between rounds once `progress` is cancelled; the caller then discards the result.
pub fn decimate(positions: &[Vec3], objective: &Objective, anchors: &[bool], stop: Stop, schedule: Schedule, evaluation: Evaluation, progress: &dyn Progress) -> Result<Decimation, TetraError> {
    let mut state = State::new(positions, objective)?;
    let initial_error = objective.error(state.total);
    let removable = |p: usize, state: &State| !anchors[p] && state.alive[p];
    let mut queue = Queue::new(positions.len(), schedule.at(positions.len(), stop.budget));
    let everyone: Vec<usize> = (0..positions.len()).collect();
    rescore(&state, &everyone, evaluation, &|p| removable(p, &state), &mut queue);

    progress.start("greedy", (positions.len() - anchors.iter().filter(|&&a| a).count()) as u64);
    let mut removals = Vec::new();
    let mut count = positions.len();
    let mut stopped = stop.reached(count);
    while !stopped && !progress.cancelled() {
        let next = queue.schedule.at(count, stop.budget);
        if next != queue.schedule {
            // The stand-in's part is done: greedy's own costs from here.
            queue.schedule = next;
            rescore(&state, &everyone, evaluation, &|p| removable(p, &state), &mut queue);
        }
        let stand_in = matches!(queue.schedule, Schedule::StandInRounds { .. });
        let round = queue.next_round(&state, stop.budget.map_or(usize::MAX, |b| count - b));
        if round.is_empty() {
            break;
        }
        let mut touched = Vec::new();
        // A round's removals share no tetrahedron: each is the same worked out before the others.
        let mut prepared: Vec<Option<Prepared>> = match (evaluation, stand_in) {
            (Evaluation::Local, _) | (_, true) => round.par_iter().map(|&(p, _)| Some(state.prepare_removal(p))).collect(),
            (Evaluation::Global, false) => round.iter().map(|_| None).collect(),
        };
        for ((p, cost), prepared) in round.into_iter().zip(&mut prepared) {
            // What the removal will do (a stand-in's draw is not).
            let change = prepared.as_ref().map_or(cost, |prepared| prepared.plan.cost);
            if stop.exceeded_by(objective.error(state.total + change)) {
                stopped = true;
                break;
            }
            let before = state.total;
            touched.extend(match prepared.take() {
                Some(prepared) => state.commit_removal(p, prepared),
                None => state.remove_globally(p),
            });
            // The cost it was drawn by is what the removal did (in a round, by independence).
            debug_assert!(stand_in || (state.total - before - cost).abs() <= 1e-9 * state.total.abs().max(1e-12), "removing {p}: cost {cost}, change {}", state.total - before);
            queue.costs[p] = None;
            count -= 1;
            removals.push(Removal { index: p, error: objective.error(state.total) });
            progress.advance(1);
        }
        touched.sort_unstable();
        touched.dedup();
        rescore(&state, &touched, evaluation, &|q| removable(q, &state), &mut queue);
        stopped |= stop.reached(count);
    }
    progress.finish();
    let next_losses: Vec<Option<f64>> = queue.costs.iter().map(|c| c.map(|c| c.loss)).collect();
    Ok(Decimation::new(initial_error, removals, &next_losses, &state.alive))
}

/// Every removable probe's current cost, and how the next removals are drawn from them.
struct Queue {
    costs: Vec<Option<Cost>>,
    schedule: Schedule,
    /// Sequential only: (cost, probe, version), with lazy deletion by version.
    heap: BinaryHeap<Reverse<Entry>>,
    versions: Vec<u32>,
}

impl Queue {
    fn new(probes: usize, schedule: Schedule) -> Queue {
        Queue { costs: vec![None; probes], schedule, heap: BinaryHeap::new(), versions: vec![0; probes] }
    }

    fn set(&mut self, p: usize, cost: Option<Cost>) {
        self.costs[p] = cost;
        if self.schedule == Schedule::Sequential {
            self.versions[p] += 1;
            if let Some(cost) = cost {
                self.heap.push(Reverse(Entry { cost, probe: p as u32, version: self.versions[p] }));
            }
        }
    }

    /// The next removals with their losses, cheapest first ([`Cost`], then the lower index), at
    /// most `limit` (≥ 1).
    fn next_round(&mut self, state: &State, limit: usize) -> Vec<(usize, f64)> {
        match self.schedule {
            Schedule::Sequential => {
                while let Some(Reverse(Entry { cost, probe, version })) = self.heap.pop() {
                    let p = probe as usize;
                    if version == self.versions[p] && state.alive[p] {
                        return vec![(p, cost.loss)];
                    }
                }
                Vec::new()
            }
            Schedule::Rounds { fraction } | Schedule::StandInRounds { fraction, .. } => {
                let mut order: Vec<(Cost, usize)> = self.costs.iter().enumerate().filter_map(|(p, c)| Some(((*c)?, p))).collect();
                order.sort_unstable();
                let wanted = ((fraction * order.len() as f64).ceil() as usize).clamp(1, limit);
                let mut blocked = vec![false; self.costs.len()];
                let mut round = Vec::with_capacity(wanted);
                for (cost, p) in order {
                    if round.len() == wanted {
                        break;
                    }
                    if !blocked[p] {
                        round.push((p, cost.loss));
                        state.neighbours(p).into_iter().for_each(|q| blocked[q as usize] = true);
                    }
                }
                round
            }
        }
    }
}

/// Recomputes the costs of the removable ones among `probes`, in parallel, and queues them.
fn rescore(state: &State, probes: &[usize], evaluation: Evaluation, removable: &(dyn Fn(usize) -> bool + Sync), queue: &mut Queue) {
    let stand_in = matches!(queue.schedule, Schedule::StandInRounds { .. });
    let fresh: Vec<(usize, Option<Cost>)> = probes
        .par_iter()
        .filter(|&&p| removable(p))
        .map(|&p| {
            let cost = match evaluation {
                _ if stand_in => state.stand_in_cost(p),
                Evaluation::Local => state.local_cost(p),
                Evaluation::Global => state.global_removal(p).map(|r| Cost { loss: r.cost, crowding: state.crowding(p, &state.neighbours(p)) }),
            };
            (p, cost)
        })
        .collect();
    for (p, cost) in fresh {
        queue.set(p, cost);
    }
}

/// A removal's rank: its change in loss, then, between equal changes, the more crowded first.
/// Equal changes are mostly probes no EP blends (all cost 0), where the objective cannot choose:
/// removing the most crowded thins the set evenly there, as a uniform placement would, where
/// the lower index would sweep whole rows away.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Cost {
    loss: f64,
    /// The mean squared distance to its Delaunay neighbours.
    crowding: f64,
}

impl Eq for Cost {}

impl Ord for Cost {
    fn cmp(&self, other: &Self) -> Ordering {
        self.loss.total_cmp(&other.loss).then(self.crowding.total_cmp(&other.crowding))
    }
}

impl PartialOrd for Cost {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// A queued candidate: ordered by cost, then probe index (the version only tells stale entries).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Entry {
    cost: Cost,
    probe: u32,
    version: u32,
}

/// What removing one probe would do.
struct Plan {
    /// The sum of the change in loss over the affected EPs.
    cost: f64,
    /// The affected EPs with their new weights (indices into the positions) and losses.
    relocated: Vec<(u32, Weights, f64)>,
    /// The points of `mesh`, as probe indices: the removed probe's neighbours (local), or all
    /// other probes (global). Their stars are the ones the removal changes.
    neighbours: Vec<u32>,
    mesh: Tetrahedralization,
}

/// A removal worked out against the current state ([`State::prepare_removal`]).
struct Prepared {
    plan: Plan,
    filling: Vec<[u32; 4]>,
}

/// The current probe set: its tetrahedra (as stars) and every EP's weights and loss.
struct State<'a> {
    positions: &'a [Vec3],
    objective: &'a Objective,
    alive: Vec<bool>,
    /// Every tetrahedron ever made (indices into the positions); the live ones are in the stars.
    tets: Vec<[u32; 4]>,
    /// The live tetrahedra around each probe.
    star: Vec<Vec<u32>>,
    weights: Vec<Weights>,
    loss: Vec<f64>,
    /// The EPs that blend each probe with a non-zero weight.
    eps_of: Vec<Vec<u32>>,
    /// Σ `loss`.
    total: f64,
}

impl<'a> State<'a> {
    fn new(positions: &'a [Vec3], objective: &'a Objective) -> Result<State<'a>, TetraError> {
        let mesh = Tetrahedralization::new(positions)?;
        let mut state = State {
            positions,
            objective,
            alive: vec![true; positions.len()],
            tets: Vec::new(),
            star: vec![Vec::new(); positions.len()],
            weights: Vec::new(),
            loss: Vec::new(),
            eps_of: vec![Vec::new(); positions.len()],
            total: 0.0,
        };
        state.add_tets(mesh.tetrahedra().iter().copied());
        state.weights = crate::eval::locate(&mesh, objective.points());
        state.loss = state.weights.iter().enumerate().map(|(e, w)| objective.loss(e, w)).collect();
        state.total = state.loss.iter().sum();
        for e in 0..state.weights.len() {
            state.register(e as u32);
        }
        Ok(state)
    }

    fn add_tets(&mut self, tets: impl IntoIterator<Item = [u32; 4]>) {
        for tet in tets {
            let id = self.tets.len() as u32;
            self.tets.push(tet);
            tet.iter().for_each(|&v| self.star[v as usize].push(id));
        }
    }

    fn register(&mut self, e: u32) {
        let w = self.weights[e as usize];
        (0..4).filter(|&k| w.weights[k] != 0.0).for_each(|k| self.eps_of[w.indices[k] as usize].push(e));
    }

    fn unregister(&mut self, e: u32) {
        let w = self.weights[e as usize];
        for k in (0..4).filter(|&k| w.weights[k] != 0.0) {
            let list = &mut self.eps_of[w.indices[k] as usize];
            if let Some(at) = list.iter().position(|&x| x == e) {
                list.remove(at);
            }
        }
    }

    /// Weights and loss of EP `e` in `mesh`, whose point `i` is probe `to_probe[i]`.
    fn relocate(&self, e: u32, mesh: &Tetrahedralization, to_probe: &[u32], hint: &mut LocateHint) -> (u32, Weights, f64) {
        let mut w = mesh.locate(self.objective.points()[e as usize], hint);
        w.indices = w.indices.map(|i| to_probe[i as usize]);
        (e, w, self.objective.loss(e as usize, &w))
    }

    fn cost_of(&self, relocated: &[(u32, Weights, f64)]) -> f64 {
        self.loss_change(relocated.iter().map(|&(e, _, loss)| (e, loss)))
    }

    /// The change in the summed loss if each EP `e` took loss `loss`.
    fn loss_change(&self, losses: impl Iterator<Item = (u32, f64)>) -> f64 {
        // `+ 0.0`: an empty sum is −0.0, which `total_cmp` puts before +0.0, and equal costs must
        // tie by index, not by the sign of zero.
        losses.map(|(e, loss)| loss - self.loss[e as usize]).sum::<f64>() + 0.0
    }

    /// How close `p`'s Delaunay neighbours are: the mean of their squared distances.
    fn crowding(&self, p: usize, neighbours: &[u32]) -> f64 {
        let at = self.positions[p].as_dvec3();
        neighbours.iter().map(|&v| self.positions[v as usize].as_dvec3().distance_squared(at)).sum::<f64>() / neighbours.len().max(1) as f64
    }

    /// The probes that share a tetrahedron with `p`, ascending.
    fn neighbours(&self, p: usize) -> Vec<u32> {
        let mut neighbours: Vec<u32> = self.star[p].iter().flat_map(|&t| self.tets[t as usize]).filter(|&v| v as usize != p).collect();
        neighbours.sort_unstable();
        neighbours.dedup();
        neighbours
    }

    /// What removing `p` costs, as [`local_removal`](Self::local_removal) scores it. A probe no EP
    /// blends costs nothing: that needs only that its neighbours span a volume, not their
    /// tetrahedralization (while most probes have no EP, this skips most of the work).
    fn local_cost(&self, p: usize) -> Option<Cost> {
        let neighbours = self.neighbours(p);
        let crowding = self.crowding(p, &neighbours);
        let loss = if self.eps_of[p].is_empty() {
            let points: Vec<Vec3> = neighbours.iter().map(|&v| self.positions[v as usize]).collect();
            crate::tetra::spans_volume(&points).then_some(0.0)
        } else {
            self.plan(p, neighbours).map(|r| r.cost)
        };
        loss.map(|loss| Cost { loss, crowding })
    }

    /// What removing `p` would cost if the EPs that blend it kept their weights and its light were
    /// what its Delaunay neighbours predict at its place: a least-squares plane through their
    /// signatures weighted by 1/d² (their weighted mean where that plane is ill-conditioned).
    /// No tetrahedralization; `None` where [`local_cost`](Self::local_cost) is.
    fn stand_in_cost(&self, p: usize) -> Option<Cost> {
        let neighbours = self.neighbours(p);
        let points: Vec<Vec3> = neighbours.iter().map(|&v| self.positions[v as usize]).collect();
        if !crate::tetra::spans_volume(&points) {
            return None;
        }
        let crowding = self.crowding(p, &neighbours);
        if self.eps_of[p].is_empty() {
            return Some(Cost { loss: 0.0, crowding });
        }
        let at = self.positions[p].as_dvec3();
        let width = self.objective.signature(p).len();
        let (mut mean, mut total_weight) = (vec![0.0; width], 0.0);
        let (mut normal, mut moments) = (DMat4::ZERO, vec![DVec4::ZERO; width]);
        for &v in &neighbours {
            let d = self.positions[v as usize].as_dvec3() - at;
            let weight = 1.0 / d.length_squared();
            let row = DVec4::new(1.0, d.x, d.y, d.z);
            total_weight += weight;
            normal += DMat4::from_cols(row * row.x, row * row.y, row * row.z, row * row.w) * weight;
            for ((m, moment), &s) in mean.iter_mut().zip(&mut moments).zip(self.objective.signature(v as usize)) {
                *m += weight * s;
                *moment += row * (weight * s);
            }
        }
        // The plane's value at the probe (d = 0) is its constant term.
        let conditioned = normal.determinant().abs() > 1e-12 * normal.x_axis.x.powi(4);
        let stand_in: Vec<f64> = match conditioned {
            true => {
                let inverse = normal.inverse();
                moments.iter().map(|&m| (inverse * m).x).collect()
            }
            false => mean.iter().map(|m| m / total_weight).collect(),
        };
        let loss = self.loss_change(self.eps_of[p].iter().map(|&e| (e, self.objective.loss_replacing(e as usize, &self.weights[e as usize], p as u32, &stand_in))));
        Some(Cost { loss, crowding })
    }

    /// Removing `p` scored on its neighbours' tetrahedralization; `None` if they are flat.
    fn local_removal(&self, p: usize) -> Option<Plan> {
        self.plan(p, self.neighbours(p))
    }

    /// [`local_removal`](Self::local_removal) with `p`'s neighbours given.
    fn plan(&self, p: usize, neighbours: Vec<u32>) -> Option<Plan> {
        let points: Vec<Vec3> = neighbours.iter().map(|&v| self.positions[v as usize]).collect();
        let mesh = Tetrahedralization::new(&points).ok()?;
        let mut hint = LocateHint::default();
        let relocated: Vec<_> = self.eps_of[p].iter().map(|&e| self.relocate(e, &mesh, &neighbours, &mut hint)).collect();
        Some(Plan { cost: self.cost_of(&relocated), relocated, neighbours, mesh })
    }

    /// Removing `p` scored on the tetrahedralization of all other probes, at every EP.
    fn global_removal(&self, p: usize) -> Option<Plan> {
        let others: Vec<u32> = (0..self.positions.len() as u32).filter(|&v| self.alive[v as usize] && v as usize != p).collect();
        let points: Vec<Vec3> = others.iter().map(|&v| self.positions[v as usize]).collect();
        let mesh = Tetrahedralization::new(&points).ok()?;
        let mut hint = LocateHint::default();
        let relocated: Vec<_> = (0..self.loss.len() as u32).map(|e| self.relocate(e, &mesh, &others, &mut hint)).collect();
        Some(Plan { cost: self.cost_of(&relocated), relocated, neighbours: others, mesh })
    }

    fn apply(&mut self, p: usize, relocated: Vec<(u32, Weights, f64)>) {
        for (e, w, loss) in relocated {
            self.unregister(e);
            self.total += loss - self.loss[e as usize];
            self.weights[e as usize] = w;
            self.loss[e as usize] = loss;
            self.register(e);
        }
        self.alive[p] = false;
    }

    /// What removing `p` changes, worked out without changing anything: its plan and the
    /// tetrahedra of its neighbours that fill its star.
    fn prepare_removal(&self, p: usize) -> Prepared {
        let plan = self.local_removal(p).expect("only probes with a plan are queued");
        let filling = self.star_filling(p, &plan);
        Prepared { plan, filling }
    }

    /// Removes `p` as [`prepare_removal`](Self::prepare_removal) worked out, splicing the
    /// filling into the mesh. Returns the probes whose star changed.
    fn commit_removal(&mut self, p: usize, Prepared { plan, filling }: Prepared) -> Vec<usize> {
        for t in std::mem::take(&mut self.star[p]) {
            for v in self.tets[t as usize] {
                self.star[v as usize].retain(|&x| x != t);
            }
        }
        self.add_tets(filling);
        self.apply(p, plan.relocated);
        plan.neighbours.iter().map(|&v| v as usize).collect()
    }

    /// Removes `p` and rebuilds every star from the tetrahedralization of the rest.
    fn remove_globally(&mut self, p: usize) -> Vec<usize> {
        let plan = self.global_removal(p).expect("only probes with a plan are queued");
        self.tets.clear();
        self.star.iter_mut().for_each(Vec::clear);
        let tets: Vec<[u32; 4]> = plan.mesh.tetrahedra().iter().map(|t| t.map(|i| plan.neighbours[i as usize])).collect();
        self.add_tets(tets);
        self.apply(p, plan.relocated);
        plan.neighbours.iter().map(|&v| v as usize).collect()
    }

    /// The tetrahedra of Del(neighbours of `p`) inside `p`'s star: flood from the star's boundary
    /// faces (the link), entering each on `p`'s side, never crossing another link face.
    fn star_filling(&self, p: usize, plan: &Plan) -> Vec<[u32; 4]> {
        let position = |v: u32| self.positions[v as usize].as_dvec3();
        let side = |face: [u32; 3], v: u32| orient_sign([face[0], face[1], face[2], v].map(position));
        let sorted = |mut f: [u32; 3]| {
            f.sort_unstable();
            f
        };
        let link: HashMap<[u32; 3], Ordering> = self.star[p]
            .iter()
            .map(|&t| {
                let tet = self.tets[t as usize];
                let at = tet.iter().position(|&v| v as usize == p).expect("a star's tetrahedra contain its centre");
                let face = sorted(opposite(tet, at));
                (face, side(face, p as u32))
            })
            .collect();
        let local_tets = plan.mesh.tetrahedra();
        let global = |t: u32| local_tets[t as usize].map(|i| plan.neighbours[i as usize]);
        let mut inside = vec![false; local_tets.len()];
        let mut stack = Vec::new();
        for t in 0..local_tets.len() as u32 {
            let tet = global(t);
            for at in 0..4 {
                let face = sorted(opposite(tet, at));
                if link.get(&face).is_some_and(|&s| side(face, tet[at]) == s) && !inside[t as usize] {
                    inside[t as usize] = true;
                    stack.push(t);
                }
            }
        }
        while let Some(t) = stack.pop() {
            let tet = global(t);
            for (at, next) in plan.mesh.neighbors(t).into_iter().enumerate() {
                let Some(next) = next else { continue };
                if !inside[next as usize] && !link.contains_key(&sorted(opposite(tet, at))) {
                    inside[next as usize] = true;
                    stack.push(next);
                }
            }
        }
        (0..local_tets.len() as u32).filter(|&t| inside[t as usize]).map(global).collect()
    }
}

/// The face of `tet` opposite its vertex `at`.
fn opposite(tet: [u32; 4], at: usize) -> [u32; 3] {
    let mut face = [0; 3];
    let mut k = 0;
    for (i, &v) in tet.iter().enumerate() {
        if i != at {
            face[k] = v;
            k += 1;
        }
    }
    face
}
