"""The Rust work a sweep runs: training and the paired evaluation, with the interpreter
released while Rust works. Parameter files are the CLI's (``ar3n train --params``,
``ar3n --config``), read by the CLI's parsers; overrides are dicts of keys as those files
have them (nested sections or dotted keys), applied on top and checked by the same code.

    policy, card = ar3n_gym.train(params={"gamma": 0.95}, steps=20000, seed=2)
    report = ar3n_gym.evaluate(policy, shapes="test", stream="report", episodes=200)
"""

import json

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
    against no assistance, ER, the constant gains and the best simple schedule; the report as
    a dict (``paired_reward``: policy − baseline per step with its Holm-corrected interval)."""
    return json.loads(_ar3n.evaluate(
        bytes(policy), config_file=_path(config_file), config=config_json(config),
        shapes=shapes, stream=stream, seed=int(seed), episodes=int(episodes),
        resamples=int(resamples)))


def paired(report, baseline):
    """The paired reward comparison against ``baseline`` (``"er"``, ``"none"``, …) of an
    :func:`evaluate` report or a model card's final evaluation set."""
    for c in report["paired_reward"]:
        if c["baseline"] == baseline:
            return c
    names = [c["baseline"] for c in report["paired_reward"]]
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
