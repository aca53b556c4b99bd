"""The Rust work a sweep runs: training, the paired evaluation and the offline cohort run,
with the interpreter released while Rust works. Parameter files are the CLI's (``ar3n train --params``,
``ar3n --config``), read by the CLI's parsers; overrides are dicts of keys as those files
have them (nested sections or dotted keys), applied on top and checked by the same code.

    policy, card = ar3n_gym.train(params={"gamma": 0.95}, steps=20000, seed=2)
    report = ar3n_gym.evaluate(policy, shapes="test", stream="report", episodes=200)
    result = ar3n_gym.cohort(20, config_file="docs/cohort/learn-slack.toml",
                             policy_file="policies/ar3n-default.onnx")
    ar3n_gym.between(result)["difference_pct"]     # policy − er, T1→T3 change, points
"""

import json
import tempfile
from pathlib import Path

from . import _ar3n
from .env import config_json

Stopped = _ar3n.Stopped


def train(*, params_file=None, params=None, config_file=None, config=None, steps=None, seed=1,
          shapes="train", eval_episodes=20, file_name="policy.onnx", on_validation=None):
    """Trains a policy as ``ar3n train`` does; returns ``(policy_bytes, card)``: the ONNX
    file and its model card (a dict: the settings, every validation point, the final
    evaluation on the validation and report patients).

    ``on_validation(point)``, if given, is called with each validation of the deterministic
    policy (a dict: ``step``, ``mean_reward``, ``margin_over_er``, ``margin_low``, …); it
    returns ``False`` to stop the run, which then raises :class:`Stopped`.
    """
    callback = None
    if on_validation is not None:
        def callback(text):
            return on_validation(json.loads(text))
    policy, card = _ar3n.train(
        params_file=_path(params_file), params=config_json(params),
        config_file=_path(config_file), config=config_json(config), steps=steps,
        seed=int(seed), shapes=shapes, eval_episodes=int(eval_episodes), file_name=file_name,
        on_validation=callback)
    return bytes(policy), json.loads(card)


def evaluate(policy, *, config_file=None, config=None, shapes="test", stream="report", seed=1,
             episodes=200, resamples=10000):
    """The paired evaluation of ``ar3n eval`` on one shape set: the policy (ONNX bytes)
    against no assistance, ER, Emken's rule, the constant gains and the best simple schedule;
    the report as a dict (``paired_reward``: policy − baseline per step with its
    Holm-corrected interval; ``paired_reward_emken``: Emken's rule, a family of its own)."""
    return json.loads(_ar3n.evaluate(
        bytes(policy), config_file=_path(config_file), config=config_json(config),
        shapes=shapes, stream=stream, seed=int(seed), episodes=int(episodes),
        resamples=int(resamples)))


def paired(report, baseline):
    """The paired reward comparison against ``baseline`` (``"er"``, ``"emken"``, …) of an
    :func:`evaluate` report or a model card's final evaluation set."""
    # Emken's rule is compared on its own, outside the Holm family (reports before it have
    # none).
    comparisons = list(report["paired_reward"])
    if report.get("paired_reward_emken") is not None:
        comparisons.append(report["paired_reward_emken"])
    for c in comparisons:
        if c["baseline"] == baseline:
            return c
    names = [c["baseline"] for c in comparisons]
    raise KeyError(f"no paired comparison with {baseline!r} (there are {names})")


def _path(p):
    return None if p is None else str(p)


def check(*, params_file=None, params=None, config_file=None, config=None, steps=None,
          shapes="train"):
    """Checks what :func:`train` would be given without training (raises ``ValueError``
    naming the key); returns the SAC parameters in effect (a dict)."""
    return json.loads(_ar3n.check(
        params_file=_path(params_file), params=config_json(params),
        config_file=_path(config_file), config=config_json(config), steps=steps, shapes=shapes))


def cohort(subjects, *, arms="policy,er", protocol="paper", seed=1, config_file=None,
           config=None, policy_file=None, teach_policy_file=None, sample_every=20, threads=1,
           before="T1", after="T3", db=None):
    """A virtual cohort as ``ar3n study run --offline --cohort N`` runs it: ``subjects``
    virtual patients in every arm of ``arms`` (``ar3n study init --arms``; the same patients
    in each), the ``protocol`` (``paper``, ``paper-short`` or a protocol file), recorded every
    ``sample_every``-th tick into a new study database ``db`` (a temporary one, deleted after,
    when not given), unblinded and analysed as ``ar3n analyze`` does. A ``policy`` or
    ``personalised`` arm runs ``policy_file``, a ``teach`` arm ``teach_policy_file``.

    Returns a dict: ``arms`` (label → assistance), ``given_arms`` (the assistances in the
    order given), ``analysis`` (the per-arm T1→T3 changes,
    the between-arm tests, the power curves and the paired comparison on the same patients),
    ``sessions`` and ``wall_s``. :func:`between` reads one pair of arms out of it.
    """
    args = dict(subjects=int(subjects), arms=arms, protocol=str(protocol), seed=int(seed),
                config_file=_path(config_file), config=config_json(config),
                policy_file=_path(policy_file), teach_policy_file=_path(teach_policy_file),
                sample_every=int(sample_every),
                threads=int(threads), before=before, after=after)
    if db is not None:
        return json.loads(_ar3n.cohort(str(db), **args))
    with tempfile.TemporaryDirectory(prefix="ar3n-cohort-") as d:
        return json.loads(_ar3n.cohort(str(Path(d, "cohort.sqlite")), **args))


def between(result, first=None, second=None):
    """One pair of arms of a :func:`cohort` result, as ``first − second`` (the assistances,
    e.g. ``"policy"`` and ``"er"``; default: the first two arms as the cohort was given them):
    the difference of the mean T1→T3 change in percentage points with Welch's interval, the
    test and its Holm-corrected p, Hedges' g, the power at this cohort's size and the least
    size of 80 % (resampled, from 10 subjects per arm), and the paired difference on the same
    patients. A figure the cohort was too small for is ``None``."""
    labels = result["arms"]
    if first is None or second is None:
        if len(result["given_arms"]) < 2:
            raise ValueError("the cohort has one arm: there is no pair to compare")
        first, second = result["given_arms"][:2]
    by_assistance = {a: l for l, a in labels.items()}
    for a in (first, second):
        if a not in by_assistance:
            raise KeyError(f"no arm {a!r} in the cohort (its arms: {sorted(by_assistance)})")
    shown = {a: f"{by_assistance[a]} ({a})" for a in (first, second)}
    an = result["analysis"]

    def oriented(pair):
        """(sign, the entry) of the entry for this pair, in either order."""
        for e in pair:
            x, y = e["arms"]
            if (x, y) == (shown[first], shown[second]):
                return 1.0, e
            if (y, x) == (shown[first], shown[second]):
                return -1.0, e
        return None, None

    def ci(sign, c):
        if c is None:
            return None
        lo, hi = sign * c[0], sign * c[1]
        return [min(lo, hi), max(lo, hi)]

    out = {"first": first, "second": second,
           "subjects": {a: next((r["subjects"] for r in an["arms"] if r["arm"] == shown[a]), 0)
                        for a in (first, second)}}
    sign, b = oriented(an["between"])
    out.update({"difference_pct": None if b is None else sign * b["difference_pct"],
                "ci95_pct": None if b is None else ci(sign, b["ci95_pct"]),
                "test": None if b is None else b["test"]["test"],
                "p": None if b is None else b["test"]["p"],
                "p_holm": None if b is None else b["p_holm"],
                "hedges_g": None if b is None else sign * b["hedges_g"]})
    sign, pw = oriented(an["cohort"]["power"])
    n = min(out["subjects"].values())
    at_n = [p for p in (pw["points"] if pw else []) if p["n"] <= n]
    out.update({"power_at_n": at_n[-1]["power"] if at_n else None,
                "power_n": at_n[-1]["n"] if at_n else None,
                "n80": None if pw is None else pw["n80"],
                "n80_normal": None if pw is None else pw["n80_normal"]})
    sign, pa = oriented(an["cohort"]["paired"])
    out.update({"paired_difference_pct": None if pa is None else sign * pa["difference_pct"],
                "paired_ci95_pct": None if pa is None else ci(sign, pa["ci95_pct"]),
                "paired_p": None if pa is None or pa["test"] is None else pa["test"]["p"]})
    return out


def check_cohort(*, arms="policy,er", protocol="paper", config_file=None, config=None,
                 policy_file=None, teach_policy_file=None, before="T1", after="T3"):
    """Checks what :func:`cohort` would be given without running it (raises ``ValueError``
    naming the argument); returns the arms' assistances in the order given."""
    return json.loads(_ar3n.check_cohort(
        arms=arms, protocol=str(protocol), config_file=_path(config_file),
        config=config_json(config), policy_file=_path(policy_file),
        teach_policy_file=_path(teach_policy_file), before=before, after=after))
