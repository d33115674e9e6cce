"""Plots of the offline reproduction, laid out like the paper's Fig 7-10 (one PNG per scenario)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

STYLE = {
    "potential_field": dict(color="tab:blue", ls="-", label="improved potential field"),
    "baseline": dict(color="black", ls="-.", label="image-moment servo [6]"),
}
JOINT_COLORS = ("tab:blue", "tab:red", "black")


def plot_scenario(scenario, logs: dict, s_star, out_dir: Path, fov_region, q_limits) -> Path:
    fig = plt.figure(figsize=(16, 9))
    fig.suptitle(f"{scenario.figure}: {scenario.title}")
    umin, umax, vmin, vmax = fov_region

    ax = fig.add_subplot(2, 3, 1)
    ax.add_patch(
        plt.Rectangle(
            (umin, vmin), umax - umin, vmax - vmin, fill=False, ls="--", color="gray", label="field-of-view region M"
        )
    )
    for method, log in logs.items():
        s = np.array(log.s)
        ax.plot(s[:, 0], s[:, 1], marker=".", ms=3, **STYLE[method])
        ax.plot(s[0, 0], s[0, 1], "o", color=STYLE[method]["color"])
    ax.plot(s_star[0], s_star[1], "r*", ms=12, label="s*")
    ax.set(xlim=(0, 1000), ylim=(1000, 0), xlabel="u (px)", ylabel="v (px)", title="(A) image space (centroid)")
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="lower left")

    ax = fig.add_subplot(2, 3, 2, projection="3d")
    for method, log in logs.items():
        p = np.array(log.camera_position)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], **STYLE[method])
    tgt = np.array(next(iter(logs.values())).target_position)
    ax.plot(tgt[:, 0], tgt[:, 1], tgt[:, 2], color="green", ls=":", label="crop")
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title="(B) Cartesian space (camera, base_link)")
    ax.legend(fontsize=7)

    ax = fig.add_subplot(2, 3, 3)
    for method, log in logs.items():
        err = np.array(log.s)[:, :3] - np.asarray(s_star)[:3]
        for i, name in enumerate(("xg", "yg", "s3")):
            ax.plot(
                err[:, i],
                ls=STYLE[method]["ls"],
                color=JOINT_COLORS[i],
                label=f"{name} ({'PF' if method == 'potential_field' else '[6]'})",
            )
    ax.axhline(0, color="gray", lw=0.5)
    ax.set(xlabel="visual cycle", ylabel="feature error (px)", title="(C) feature errors")
    ax.legend(fontsize=7, ncol=2)

    ax = fig.add_subplot(2, 3, 4)
    for method, log in logs.items():
        v = np.array(log.camera_velocity_base)
        for i, name in enumerate("xyz"):
            ax.plot(
                v[:, i],
                ls=STYLE[method]["ls"],
                color=JOINT_COLORS[i],
                label=f"v{name} ({'PF' if method == 'potential_field' else '[6]'})",
            )
    ax.set(xlabel="visual cycle", ylabel="camera velocity (m/s)", title="(D) camera velocity (base_link)")
    ax.legend(fontsize=7, ncol=2)

    q_min, q_max = q_limits
    for j, method in enumerate(logs):
        ax = fig.add_subplot(2, 3, 5 + j)
        q = np.array(logs[method].q)
        for i in range(3):
            ax.plot(q[:, i], color=JOINT_COLORS[i], ls=STYLE[method]["ls"], label=f"q{i + 1}")
            ax.axhline(q_min[i], color=JOINT_COLORS[i], lw=0.8, ls=":")
            ax.axhline(q_max[i], color=JOINT_COLORS[i], lw=0.8, ls=":")
        ax.set(
            xlabel="visual cycle",
            ylabel="joint angle (rad)",
            title=f"({'E' if j == 0 else 'F'}) joints, {STYLE[method]['label']} (dotted: limits)",
        )
        ax.legend(fontsize=7)

    fig.tight_layout()
    path = Path(out_dir) / f"{scenario.name}.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
