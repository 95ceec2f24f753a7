"""What the policy loss pays for a steady offset against the command change that removes it.

    python -m tdcr_training.loss_tradeoff --config cpu [--doc docs/neural_policy.md]

Prints the table of a policy preset (or YAML file); --doc writes it between the document's
<!-- tradeoff:begin --> and <!-- tradeoff:end --> markers.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from tdcr_core.doc_markers import write_marked
from tdcr_core.observation import U_MAX
from tdcr_training import training_config
from tdcr_training.policy import LossConfig, discount_weights


def loss_tradeoff(loss: LossConfig, n_rollout: int,
                  offsets_mm: tuple[float, ...] = (0.1, 0.3, 0.5, 1.0, 5.0)) -> list[tuple]:
    """What the objective pays for a steady offset against the command change that removes it.

    A steady position offset e on every axis costs (e / tol_p)^2 per step, i.e. that much in
    total (the step weights sum to one). Removing it takes a velocity pulse: every motor's
    command steps by du at the first step and back at the next, costing (w_0 + w_1) (du / tol_du)^2
    with w_i the step weights. A pulse pays off while it is below the break-even height
    du* = tol_du (e / tol_p) / sqrt(w_0 + w_1). Rows: offset [mm], offset cost, du* [mm/s], du* / u_max.
    """
    weights = discount_weights(n_rollout, loss.discount)
    w0 = float(weights[0] + weights[1]) / 2
    rows = []
    for e_mm in offsets_mm:
        ratio = e_mm * 1e-3 / loss.position_tolerance
        du_star = loss.command_change_tolerance * ratio / np.sqrt(2.0 * w0)
        rows.append((e_mm, ratio ** 2, du_star * 1e3, du_star / U_MAX))
    return rows


def tradeoff_markdown(loss: LossConfig, n_rollout: int) -> str:
    """loss_tradeoff as a markdown table with the tolerances it rests on."""
    lines = [f"tolerances: position {loss.position_tolerance * 1e3:.3g} mm, rotation "
             f"{np.degrees(loss.rotation_tolerance):.3g} deg (per axis), command change "
             f"{loss.command_change_tolerance * 1e3:.3g} mm/s per tick ({loss.command_change_tolerance / U_MAX:.3g} "
             f"u_max); N_r {n_rollout}, lambda {loss.discount}, first-step weight "
             f"{float(discount_weights(n_rollout, loss.discount)[0]):.4f}; a pulse below du* costs less than "
             "the offset", "",
             "| steady offset per axis [mm] | its cost | break-even pulse du* [mm/s] | du* / u_max |",
             "|---|---|---|---|"]
    lines += [f"| {e:g} | {cost:.3g} | {du:.3g} | {frac:.3g} |" for e, cost, du, frac in loss_tradeoff(loss, n_rollout)]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the loss trade-off of a policy preset; --doc FILE writes it between FILE's tradeoff markers."""
    parser = argparse.ArgumentParser(description="The policy loss's trade-off: steady offset against correction.")
    parser.add_argument("--config", default="cpu", help="policy preset or YAML file")
    parser.add_argument("--doc", type=Path, default=None, help="markdown file with <!-- tradeoff:begin/end -->")
    args = parser.parse_args(argv)
    try:
        config = training_config.load_config(args.config, (), training_config.POLICY, training_config.POLICY_PRESETS)
    except training_config.ConfigError as error:
        print(f"loss_tradeoff: {error}", file=sys.stderr)
        return 1
    table = tradeoff_markdown(LossConfig(**config["loss"]), int(config["train"]["n_rollout"]))
    print(table)
    if args.doc:
        try:
            write_marked(args.doc, "tradeoff", table)
        except (ValueError, OSError) as error:
            print(f"loss_tradeoff: {error}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
