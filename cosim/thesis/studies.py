"""What the reproduction runs: every study of the thesis's chapters 6 and 7 as batch cases.

A case is a built-in scenario plus ``--set`` overrides and a number of runs; all cases use the
same root seed, so cases that differ in one key see the same noise (common random numbers).
The set-ups follow the thesis as converted to our signs (docs/design.md; the inventory of its
findings is summarised in docs/thesis-reproduction.md): chapter 6 uses the MSC-EKF with P2 and
a right 4 s S-turn at 4 deg/s, dr = 300 m and dv = 10 m/s fixed, 30 runs; chapter 7 uses the
IMM with P1, UAV right S-turns at 3-7 s and 14-18 s, and a target S-turn 8-14 s, right first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

SEED = 1
RUNS = 30
MONTE_CARLO_RUNS = 200

# The thesis's tracker set-up, set explicitly under every case (the product's defaults are
# not the thesis's): its start (initial range and head-on closing speed, zero line-of-sight
# rates, the first bearing used twice), P2, fixed errors dr = 300 m, dv = 10 m/s, its filter
# process noise 0.1 mm/s^2, P1 (where used) at the true geometry, its three-model IMM, and no
# track-health rule (the thesis has none); no collision-risk figures either (the thesis has
# none, and they cost the study time). A case's own overrides come after these.
THESIS_SETTINGS = (
    "tracker.initial_guess=thesis", "tracker.p_init=P2", "tracker.random_initial_errors=false",
    "tracker.range_error_m=300", "tracker.speed_error_mps=10", "tracker.sigma_q_mps2=1e-4",
    "tracker.p1_geometry=truth", "tracker.imm_models=thesis", "tracker.health=false",
    "daa.enabled=false",
)


def _seg(kind, start, duration, direction="right", rate=4.0):
    return (f'{{kind="{kind}", start_s={start}, duration_s={duration}, '
            f'direction="{direction}", rate_dps={rate}}}')


def uav(*segments):
    return f"uav.maneuvers=[{', '.join(segments)}]"


def target(*segments):
    return f"target.maneuvers=[{', '.join(segments)}]"


def s_turn(start=5.0, duration=4.0, direction="right", rate=4.0):
    return _seg("s-turn", start, duration, direction, rate)


def ss_turn(start=5.0, duration=4.0, direction="right", rate=4.0):
    return _seg("ss-turn", start, duration, direction, rate)


def ct(start, duration, direction, rate):
    return _seg("ct", start, duration, direction, rate)


NO_UAV_TURN = uav()
RANDOM_ERRORS = "tracker.random_initial_errors=true"
# Chapter 7 (thesis table 7.1): UAV S-turns 3-7 s and 14-18 s, target S-turn 8-14 s.
CH7_UAV = uav(s_turn(3.0), s_turn(14.0))
CH7 = ("tracker.filter=imm", "tracker.p_init=P1", CH7_UAV, "duration_s=18")


def ch7_target(rate, direction="right"):
    return target(s_turn(8.0, 6.0, direction, rate))


@dataclass(frozen=True)
class Case:
    label: str
    scenario: str
    overrides: tuple = ()
    runs: int = RUNS
    thesis: bool = True  # under the thesis's tracker set-up; False: the product's defaults

    @property
    def key(self):
        return (self.scenario, self.overrides, self.runs, self.thesis)

    @property
    def settings(self):
        """The --set list the case runs with: the thesis's tracker set-up (unless it runs
        the product's defaults), then its own."""
        return [*(THESIS_SETTINGS if self.thesis else ()), *self.overrides]


@dataclass
class Study:
    key: str
    title: str
    figures: str  # the thesis's figure numbers
    cases: list
    t_max: float = 20.0
    plot: str = "rmse"  # rmse | sigma | probabilities | grid | consistency | bound
    panels: list = field(default_factory=list)  # for "grid": (panel label, [cases])


def chapter6():
    P2 = ()
    out = [
        Study("p1-vs-p2", "P1 against P2, scenario A, right 4 s S-turn at 5 s", "6.1-6.4", [
            Case("P1 (thesis's, target speed)", "thesis-A",
                 ("tracker.p_init=P1", "tracker.p1_speed_term=target")),
            Case("P1 (closing speed)", "thesis-A", ("tracker.p_init=P1",)),
            Case("P2", "thesis-A", P2),
            Case("P2, reflect rule", "thesis-A", ("tracker.range_rule=reflect",)),
        ]),
        Study("p1-vs-p2-sigma", "RMSE against filter sigma per state, P1 and P2", "6.1, 6.3", [
            Case("P1 (thesis's, target speed)", "thesis-A",
                 ("tracker.p_init=P1", "tracker.p1_speed_term=target")),
            Case("P2", "thesis-A", P2),
        ], plot="sigma"),
        Study("s-vs-ss", "S- and SS-turns of several lengths at 5 s, scenario A", "6.5", [
            Case("none", "thesis-A", (NO_UAV_TURN,)),
            *[Case(f"S-turn {d:g} s", "thesis-A", (uav(s_turn(5.0, d)),)) for d in (1, 3, 5)],
            *[Case(f"SS-turn {d:g} s", "thesis-A", (uav(ss_turn(5.0, d)),)) for d in (2, 6, 10)],
        ], t_max=18.0),
        Study("start-time", "Start time t_i of a right 4 s S-turn, scenario A", "6.6", [
            Case("none", "thesis-A", (NO_UAV_TURN,)),
            *[Case(f"t_i = {ti:g} s", "thesis-A", (uav(s_turn(ti)),)) for ti in (0.2, 1, 5, 11)],
        ], t_max=18.0),
    ]
    for name, fig, t_max in (("A", "6.7", 18.0), ("B", "6.8", 20.0)):
        out.append(Study(f"left-right-{name}", f"Right against left 4 s S-turn, scenario {name}",
                         fig, [Case("none", f"thesis-{name}", (NO_UAV_TURN,)), *[
                             Case(f"{side}, t_i = {ti:g} s", f"thesis-{name}",
                                  (uav(s_turn(ti, 4.0, side)),))
                             for ti in (1, 3, 5) for side in ("right", "left")]], t_max=t_max))
    out.append(Study("collision-C", "Collision course, scenario C", "6.9", [
        Case("none", "thesis-C", (NO_UAV_TURN,)),
        *[Case(f"t_i = {ti:g} s", "thesis-C", (uav(s_turn(ti)),)) for ti in (1, 5)],
    ]))
    for beta, fig in ((0.0, "6.10-6.11"), (-2.0, "6.12")):
        cases = []
        for alpha in (0.1, 5.0, 10.0):
            g = (f"geometry.alpha_deg={alpha}", f"geometry.beta_deg={beta}")
            cases.append(Case(f"alpha {alpha:g}, S-turn at 5 s", "thesis-A", g))
            cases.append(Case(f"alpha {alpha:g}, no maneuver", "thesis-A", (*g, NO_UAV_TURN)))
        out.append(Study(f"alpha-beta{beta:g}", f"Target velocity direction alpha, beta = "
                         f"{beta:g} deg", fig, cases, t_max=18.0 if beta == 0 else 16.0))
    ti_cases = (("t_i = 5 s", (uav(s_turn(5.0)),)), ("t_i = 1 s", (uav(s_turn(1.0)),)),
                ("none", (NO_UAV_TURN,)))
    for dv, fig in ((0, "6.13"), (-10, "E.1"), (10, "E.2")):
        out.append(Study(f"range-error-dv{dv:+d}", f"Initial range error, dv = {dv:+d} m/s",
                         fig, [Case(f"{lab}, dr = {dr} m", "thesis-A",
                                    (*o, f"tracker.range_error_m={dr}",
                                     f"tracker.speed_error_mps={dv}"))
                               for lab, o in ti_cases for dr in (0, 200, 600, 1200)],
                         t_max=18.0))
    panels = []
    for lab, o in ti_cases:
        panels.append((lab, [Case(f"{lab}, dr = {dr}, dv = {dv}", "thesis-A",
                                  (*o, f"tracker.range_error_m={dr}",
                                   f"tracker.speed_error_mps={dv}", "duration_s=18"))
                             for dv in (-30, -10, 0, 10, 30)
                             for dr in (-600, -300, 0, 300, 600, 900, 1200)]))
    out.append(Study("error-grid", "Time-mean RMSE of rrel over the grid of dr and dv", "6.14",
                     [c for _, cs in panels for c in cs], plot="grid", panels=panels))
    out.append(Study("target-turn-ekf", "MSC-EKF against a target S-turn 8-14 s", "6.15", [
        Case(f"omega_t = {w:g} deg/s", "thesis-A",
             (uav(s_turn(3.0), s_turn(14.0)), ch7_target(w)) if w else
             (uav(s_turn(3.0), s_turn(14.0)),)) for w in (0.0, 1.25, 2.5)], t_max=16.0))
    for name, fig, t_max in (("A", "6.16", 18.0), ("B", "6.17", 20.0), ("C", "6.18", 18.0),
                             ("D", "6.19", 7.0)):
        out.append(Study(f"monte-carlo-{name}", f"MSC-EKF Monte Carlo, scenario {name}", fig, [
            Case(lab, f"thesis-{name}", (*o, RANDOM_ERRORS), MONTE_CARLO_RUNS)
            for lab, o in ti_cases], t_max=t_max))
    return out


def chapter7():
    rate_sample = ('sample={"target.maneuvers[0].rate_dps" = {dist = "normal", mean = 10, '
                   'sigma = 5}}')
    out = [
        Study("imm-vs-ekf", "IMM (P1) against MSC-EKF (P2), target flying straight", "7.1", [
            Case("IMM, P1", "thesis-A", CH7),
            Case("MSC-EKF, P2", "thesis-A", (CH7_UAV, "duration_s=18")),
        ], t_max=16.0),
        Study("imm-target-s", "IMM, target S-turns at 5-20 deg/s", "7.2-7.3", [
            Case(f"omega_t = {w:g} deg/s", "thesis-A", (*CH7, ch7_target(w)))
            for w in (5, 10, 15, 20)], t_max=16.0),
        Study("imm-target-s-probabilities", "IMM model probabilities, target S-turns",
              "7.3", [Case(f"omega_t = {w:g} deg/s", "thesis-A", (*CH7, ch7_target(w)))
                      for w in (5, 10, 15, 20)], t_max=16.0, plot="probabilities"),
        Study("imm-beyond-max", "IMM, target S-turns beyond omega_max (25, 30 deg/s)", "7.4", [
            Case(f"omega_t = {w:g} deg/s", "thesis-A", (*CH7, ch7_target(w)))
            for w in (25, 30)], t_max=16.0),
        Study("imm-time-varying", "IMM, time-varying target turn rate", "7.5", [
            Case("+5, +10, +5, -5, -10, -5 deg/s", "thesis-A", (
                *CH7, 'target.maneuvers=[{kind="rate-table", times_s=[8, 9, 10, 11, 12, 13, '
                '14], rates_dps=[5, 10, 5, -5, -10, -5]}]'))], t_max=16.0),
        Study("imm-platform", "IMM, platform maneuvers none / one / two / continuous", "7.6", [
            Case("none", "thesis-A", (*CH7, ch7_target(10), uav())),
            Case("one S-turn (3-7 s)", "thesis-A", (*CH7, ch7_target(10), uav(s_turn(3.0)))),
            Case("two S-turns (3-7, 14-18 s)", "thesis-A", (*CH7, ch7_target(10))),
            Case("continuous S-turns", "thesis-A", (*CH7, ch7_target(10), uav(
                *[s_turn(t0) for t0 in (0, 4, 8, 12, 16)]))),
        ], t_max=18.0),
        Study("imm-range-error", "IMM, initial range error (dv = 0)", "7.7", [
            Case(f"dr = {dr} m", "thesis-A", (*CH7, ch7_target(10),
                                             f"tracker.range_error_m={dr}",
                                             "tracker.speed_error_mps=0"))
            for dr in (0, 200, 600, 1200)], t_max=18.0),
    ]
    mc = (*CH7, RANDOM_ERRORS, "tracker.likelihood=innovation", rate_sample)
    single = target(ct(8.0, 3.0, "right", 10.0))
    out += [
        Study("imm-monte-carlo-A", "IMM Monte Carlo, scenario A, innovation likelihood",
              "7.8-7.11", [
                  Case("S-turn", "thesis-A", (*mc, ch7_target(10)), MONTE_CARLO_RUNS),
                  Case("single turn", "thesis-A", (*mc, single), MONTE_CARLO_RUNS),
                  Case("S-turn, Gaussian likelihood", "thesis-A",
                       (*CH7, RANDOM_ERRORS, rate_sample, ch7_target(10)), MONTE_CARLO_RUNS),
              ], t_max=16.0),
        Study("imm-monte-carlo-B", "IMM Monte Carlo, scenario B (target turns toward the UAV)",
              "7.12-7.13", [
                  Case("S-turn", "thesis-B", (*mc, ch7_target(10, "left")), MONTE_CARLO_RUNS),
                  Case("S-turn, Gaussian likelihood", "thesis-B",
                       (*CH7, RANDOM_ERRORS, rate_sample, ch7_target(10, "left")),
                       MONTE_CARLO_RUNS),
              ], t_max=18.0),
        Study("imm-monte-carlo-C", "IMM Monte Carlo, scenario C", "7.14-7.15", [
            Case("S-turn", "thesis-C", (*mc, ch7_target(10)), MONTE_CARLO_RUNS),
            Case("S-turn, Gaussian likelihood", "thesis-C",
                 (*CH7, RANDOM_ERRORS, rate_sample, ch7_target(10)), MONTE_CARLO_RUNS),
        ], t_max=18.0),
        Study("imm-monte-carlo-A-probabilities", "IMM Monte Carlo model probabilities, A",
              "7.8, 7.10", [Case("S-turn", "thesis-A", (*mc, ch7_target(10)), MONTE_CARLO_RUNS),
                            Case("single turn", "thesis-A", (*mc, single), MONTE_CARLO_RUNS)],
              t_max=16.0, plot="probabilities"),
    ]
    return out


def beyond():
    """Consistency and the bound: what the thesis lacks."""
    consistent = ("tracker.p_init=P1", RANDOM_ERRORS, "tracker.p1_geometry=guess")
    return [
        Study("consistency", "NEES and NIS, MSC-EKF, scenario A without maneuver, random "
              "initial errors", "(new)", [
                  Case("P1", "thesis-A", ("tracker.p_init=P1", RANDOM_ERRORS, NO_UAV_TURN),
                       MONTE_CARLO_RUNS),
                  Case("P2", "thesis-A", (RANDOM_ERRORS, NO_UAV_TURN), MONTE_CARLO_RUNS),
              ], plot="consistency"),
        Study("consistency-maneuver", "NEES and NIS with the default S-turn", "(new)", [
            Case("P1", "thesis-A", ("tracker.p_init=P1", RANDOM_ERRORS), MONTE_CARLO_RUNS),
            Case("P2", "thesis-A", (RANDOM_ERRORS,), MONTE_CARLO_RUNS),
        ], plot="consistency"),
        Study("bound", "RMSE against the Cramér-Rao bound, scenario A, default S-turn, random "
              "initial errors", "(new)", [
                  Case("MSC-EKF, P1 at the guess", "thesis-A", consistent, 500),
                  Case("MSC-EKF, P2 (thesis ch. 6)", "thesis-A", (RANDOM_ERRORS,), 500),
                  Case("no maneuver, P1", "thesis-A", (*consistent, NO_UAV_TURN), 500),
                  Case("product defaults", "thesis-A", (), 500, thesis=False),
              ], plot="bound"),
    ]


def all_studies():
    return chapter6() + chapter7() + beyond()


def quick(studies, runs=4, monte_carlo_runs=8):
    """The same studies with few runs (a smoke test): grids thinned to their corners."""
    out = []
    for s in studies:
        def shrink(c):
            return Case(c.label, c.scenario, c.overrides,
                        runs if c.runs <= RUNS else monte_carlo_runs, c.thesis)
        cases = [shrink(c) for c in s.cases]
        panels = [(lab, [shrink(c) for c in cs[::8]]) for lab, cs in s.panels]
        if s.plot == "grid":
            cases = [c for _, cs in panels for c in cs]
        out.append(Study(s.key, s.title, s.figures, cases, s.t_max, s.plot, panels))
    return out
