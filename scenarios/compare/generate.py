"""Generate the comparison scenarios in scenarios/compare/ (run from the repository root:
``python scenarios/compare/generate.py``). Every output is a complete scenario file."""

import copy
from pathlib import Path

import yaml

OUT = Path("scenarios/compare")
ROBOT = {
    "urdf": "../../robots/planar2.urdf",
    "gravity": [0.0, -9.81, 0.0],
    "joints": {"default": {"stiffness": 100.0, "damping": 0.0, "rotor_inertia": 0.05}},
    "initial": {"q": [0.0, 1.5]},
}
TRAJ = {
    "type": "circle",
    "center": [1.2, 0.6],
    "radius": 0.3,
    "axes": ["x", "y"],
    "angular_velocity": 1.0,
    "ramp": 2.0,
    "start_angle": 0.0,
}
CG = {
    "type": "colbaugh_gallegos",
    "rate": 10000.0,
    "nominal_stiffness": 100.0,
    "gains": {
        "k1": 0.1,
        "k2": 2.0,
        "gamma": 20.0,
        "ka": 1.0,
        "epsilon": 1.0,
        "lambda": 50.0,
        "sigma": [0.1, 0.1, 0.1],
        "beta": [2000.0, 2000.0, 2000.0],
        "b": 1.0,
        "f0": 0.0,
    },
}
RIGID = {
    "type": "rigid_pbac",
    "rate": 1000.0,
    "gains": {
        "k1": 0.1,
        "k2": 2.0,
        "gamma": 20.0,
        "sigma": [0.1, 0.1, 0.1],
        "beta": [2000.0, 2000.0, 2000.0],
    },
}
PD = {"type": "pd_gravity", "rate": 1000.0, "gains": {"kp": 200.0, "kd": 10.0}}
SP = {
    "type": "singular_perturbation",
    "rate": 1000.0,
    "gains": {"kp": 100.0, "kd": 20.0, "kv": 2.0},
}
FL = {"type": "feedback_linearization", "rate": 1000.0, "gains": {"poles": 20.0}}
WRONG = {"joints": {"default": {"stiffness": 70.0}}, "mass_scale": {"link2": 1.3}}
DEMO_CRIT = [
    {"name": "tracking", "type": "error_ball", "after": 5.0, "radius": 0.002},
    {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 1000.0},
]


class Flow(list):
    pass


def flow_rep(d, data):
    return d.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)


yaml.SafeDumper.add_representer(Flow, flow_rep)


def flowify(o):
    if isinstance(o, dict):
        return {k: flowify(v) for k, v in o.items()}
    if isinstance(o, list):
        if all(isinstance(x, (int, float)) for x in o):
            return Flow(o)
        return [flowify(x) for x in o]
    return o


def scenario(
    name,
    description,
    controller,
    *,
    robot=ROBOT,
    traj=TRAJ,
    duration=11.5,
    dt=1e-4,
    criteria=DEMO_CRIT,
    expect="pass",
    header="",
):
    d = {
        "name": name,
        "description": description,
        "robot": copy.deepcopy(robot),
        "task": {"frame": "ee", "coordinates": ["x", "y"]},
    }
    if traj is not None:
        d["trajectory"] = copy.deepcopy(traj)
    d["controller"] = copy.deepcopy(controller)
    d["simulation"] = {"duration": duration, "dt": dt}
    d["criteria"] = copy.deepcopy(criteria)
    if expect != "pass":
        d["expect"] = expect
    return header + yaml.safe_dump(flowify(d), sort_keys=False, width=100)


def write(rel, text):
    if "/" in rel:
        text = text.replace("../../robots/", "../../../robots/")
    p = OUT / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    print(p)


def wrapdesc(s):
    return " ".join(s.split())


# ---- each controller's own scenario
write(
    "rigid_pbac_soft_joint.yaml",
    scenario(
        "rigid_pbac_soft_joint",
        wrapdesc("""The paper's adaptive law applied as if the joints were rigid (u = T_d) on the
    demo's soft joints (K = 100 N m/rad, no damping). Nothing damps the rotor-spring mode: the
    arm oscillates with growing amplitude and the run stops within half a second (the Jacobian
    goes singular or the state non-finite), far from the error ball. Expected to fail: this is
    what ignoring the flexibility costs."""),
        RIGID,
        duration=9.0,
        criteria=[{"name": "tracking", "type": "error_ball", "after": 2.0, "radius": 0.002}],
        expect="fail",
    ),
)
write(
    "pd_gravity_circle.yaml",
    scenario(
        "pd_gravity_circle",
        wrapdesc("""Motor-side PD with gravity compensation and feed-forward along the desired
    path (Tomei-style), with the exact nominal model (the default: the plant's own URDF and
    joint parameters), tracks the demo circle to about 1e-5 m."""),
        PD,
        duration=9.0,
        criteria=[
            {"name": "tracking", "type": "error_ball", "after": 2.5, "radius": 1.0e-4},
            {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 100.0},
        ],
    ),
)
stiff = copy.deepcopy(ROBOT)
stiff["joints"]["default"]["stiffness"] = 1000.0
write(
    "singular_perturbation_stiff.yaml",
    scenario(
        "singular_perturbation_stiff",
        wrapdesc("""Spong's composite control (rigid computed torque on the slow model plus
    damping of the deflection rate) on stiff joints (K = 1000 N m/rad), where the singular
    perturbation argument applies: it tracks the circle to better than 1e-4 m. On the demo's soft
    joints (scenarios/compare/planar2_exact/) its error is about ten times larger."""),
        SP,
        robot=stiff,
        duration=9.0,
        criteria=[
            {"name": "tracking", "type": "error_ball", "after": 2.5, "radius": 2.0e-4},
            {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 100.0},
        ],
    ),
)
write(
    "feedback_linearization_circle.yaml",
    scenario(
        "feedback_linearization_circle",
        wrapdesc("""Exact feedback linearization of the task coordinates (Spong 1987) with the
    full, exact nominal model: every coordinate's error obeys (s + 20)^4 e = 0, driven by
    x_d up to its fourth derivative. The "knows everything" reference: a few 1e-5 m."""),
        FL,
        duration=9.0,
        criteria=[
            {"name": "tracking", "type": "error_ball", "after": 2.5, "radius": 1.0e-4},
            {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 100.0},
        ],
    ),
)
nograv = copy.deepcopy(ROBOT)
nograv["gravity"] = [0.0, 0.0, 0.0]
OL = {
    "type": "open_loop",
    "rate": 1000.0,
    "table": {"file": "open_loop_torques.csv", "interpolation": "linear"},
    "signals": [
        {
            "joint": "j1",
            "shape": "chirp",
            "amplitude": 0.2,
            "frequency": 0.2,
            "frequency_end": 3.0,
            "sweep": 4.0,
        },
        {"joint": "j2", "shape": "square", "amplitude": 0.05, "frequency": 0.5},
    ],
}
write(
    "open_loop_identification.yaml",
    scenario(
        "open_loop_identification",
        wrapdesc("""An identification run: without gravity, open-loop motor torques (a table of
    pulses from open_loop_torques.csv plus a 0.2 -> 3 Hz chirp on j1 and a square wave on j2)
    excite the arm. Nothing tracks anything; the criteria bound the motion and the joint
    torques, and the recorded u is exactly the commanded signal."""),
        OL,
        robot=nograv,
        traj=None,
        duration=4.0,
        criteria=[
            {"name": "motion", "type": "signal_bound", "signal": "theta", "max_abs": 6.0},
            {"name": "joint_torque", "type": "signal_bound", "signal": "tau_J", "max_abs": 5.0},
            {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 1.0},
        ],
    ),
)
(OUT / "open_loop_torques.csv").write_text(
    "t,j1,j2\n0.0,0.0,0.0\n0.5,0.0,0.0\n0.6,0.3,0.0\n1.0,0.3,0.0\n1.1,0.0,0.0\n"
    "2.0,0.0,0.0\n2.1,0.0,-0.1\n2.5,0.0,-0.1\n2.6,0.0,0.0\n4.0,0.0,0.0\n"
)

# ---- the comparisons on the planar arm: exact and wrong nominal model
names = {
    "colbaugh_gallegos": CG,
    "rigid_pbac": RIGID,
    "pd_gravity": PD,
    "singular_perturbation": SP,
    "feedback_linearization": FL,
}
for key, c in names.items():
    exp = "fail" if key == "rigid_pbac" else "pass"
    write(
        f"planar2_exact/{key}.yaml",
        scenario(
            f"planar2_exact_{key}",
            wrapdesc(
                f"""The demo (planar arm, soft joints, circle) under {key}; model-based
        controllers get the exact nominal model. Compare with
        `rlfj compare scenarios/compare/planar2_exact/*.yaml`."""
                + (" Expected to fail (u = T_d ignores the flexibility)." if exp == "fail" else "")
            ),
            c,
            expect=exp,
        ),
    )
WRONG_NOTE = {
    "colbaugh_gallegos": "The paper's controller uses no model: the same run as planar2_exact",
    "pd_gravity": "Its feed-forward is built on the model: error ball about 0.3 m",
    "singular_perturbation": "Its computed torque uses M, h and B of the model: about 0.02 m",
    "feedback_linearization": (
        "It inverts the model exactly, so it inherits its error: about 0.05 m"
    ),
}
for key in ("colbaugh_gallegos", "pd_gravity", "singular_perturbation", "feedback_linearization"):
    c = copy.deepcopy(names[key])
    if key != "colbaugh_gallegos":
        c["model"] = copy.deepcopy(WRONG)
    exp = "pass" if key == "colbaugh_gallegos" else "fail"
    write(
        f"planar2_wrong_model/{key}.yaml",
        scenario(
            f"planar2_wrong_model_{key}",
            wrapdesc(
                f"""The demo under {key} with a wrong nominal model: joint stiffness 70
        instead of 100 N m/rad, and a distal link (with its payload) 30% heavier than the
        plant's (controller.model).
        {WRONG_NOTE[key]}."""
                + (" Expected to fail the demo's 2 mm ball." if exp == "fail" else "")
            ),
            c,
            expect=exp,
        ),
    )

# ---- the 7-DOF arm (KUKA iiwa 14), if its scenario is there
IIWA = Path("scenarios/iiwa14_waypoints_arm_angle.yaml")
if IIWA.is_file():
    src = yaml.safe_load(IIWA.read_text())
    src["robot"]["urdf"] = "../../robots/iiwa14.urdf"  # write() adds the level
    ictrl = {
        "colbaugh_gallegos": src["controller"],
        "pd_gravity": {"type": "pd_gravity", "rate": 1000.0, "gains": {"kp": 2000.0, "kd": 50.0}},
        "singular_perturbation": {
            "type": "singular_perturbation",
            "rate": 1000.0,
            "gains": {"kp": 100.0, "kd": 20.0, "kv": 20.0},
        },
        "feedback_linearization": {
            "type": "feedback_linearization",
            "rate": 1000.0,
            "gains": {"poles": 20.0},
        },
    }
    K = {
        "default": 5000.0,
        "joint1": 8000.0,
        "joint2": 8000.0,
        "joint5": 3000.0,
        "joint6": 2000.0,
        "joint7": 2000.0,
    }
    iwrong = {
        "joints": {k: {"stiffness": round(0.7 * v, 6)} for k, v in K.items()},
        "mass_scale": 1.3,
    }

    def iiwa(name, desc, c, expect):
        d = copy.deepcopy(src)
        d["name"] = name
        d["description"] = desc
        d["controller"] = copy.deepcopy(c)
        if expect != "pass":
            d["expect"] = expect
        else:
            d.pop("expect", None)
        return yaml.safe_dump(flowify(d), sort_keys=False, width=100)

    notes = {
        "feedback_linearization": " It is exact only without transmission damping, which "
        "this arm has (2..10 N m s/rad): expected to fail."
    }
    for key, c in ictrl.items():
        exp = "fail" if key == "feedback_linearization" else "pass"
        write(
            f"iiwa14_exact/{key}.yaml",
            iiwa(
                f"iiwa14_exact_{key}",
                wrapdesc(f"""The 7-DOF iiwa 14 path of scenarios/iiwa14_waypoints_arm_angle.yaml
            (3-D path, orientation held, arm angle controlled) under {key}; model-based
            controllers get the exact nominal model.""")
                + notes.get(key, ""),
                c,
                exp,
            ),
        )
    for key, c in ictrl.items():
        c = copy.deepcopy(c)
        if key != "colbaugh_gallegos":
            c["model"] = copy.deepcopy(iwrong)
        exp = "pass" if key == "colbaugh_gallegos" else "fail"
        write(
            f"iiwa14_wrong_model/{key}.yaml",
            iiwa(
                f"iiwa14_wrong_model_{key}",
                wrapdesc(f"""The iiwa 14 path under {key} with a wrong nominal model: every joint
            stiffness 30% low and every link (with the payload) 30% heavy
            (controller.model).""")
                + (
                    " The paper's controller uses no model: the same run as iiwa14_exact."
                    if key == "colbaugh_gallegos"
                    else " Expected to fail."
                ),
                c,
                exp,
            ),
        )
