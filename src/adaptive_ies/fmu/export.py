"""Write the sampled direct MRAC of a controller as an FMI 2.0 co-simulation FMU (C code, no Python).

:func:`export_fmu` generates one self-contained C file from ``template.c`` and the law's numbers
(:func:`~adaptive_ies.fmu.law.sampled_law`; every number written as a C99 hexadecimal float, so
exactly), the ``modelDescription.xml`` with the variables' units and descriptions, compiles the
binary for linux64 with the system C compiler (``cc``/``gcc``, or ``$CC``), and zips::

    modelDescription.xml
    binaries/linux64/<identifier>.so
    sources/<identifier>.c          (with <SourceFiles> in the model description: build it elsewhere)
    documentation/index.html        (the variables and how to step the FMU)
"""

from __future__ import annotations

import datetime
import hashlib
import os
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from importlib import resources
from os import PathLike
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from .. import __version__
from ..exceptions import AdaptiveIESError, ValidationError
from ..laws.base import total
from ..laws.l1 import L1
from ..models.plant import Plant
from ..simulation import kernel as _kernel
from .law import SampledLaw

__all__ = ["export_fmu", "export_plant_fmu", "c_source", "model_description", "variables", "plant_variables",
           "FMUBuildError", "CFLAGS"]

#: The compiler flags of the linux64 binary: no floating-point contraction (no fused multiply-add),
#: so the binary does the package's arithmetic exactly.
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared", "-fvisibility=hidden")


class FMUBuildError(AdaptiveIESError):
    """No C compiler, or the generated code did not compile."""


def _hex(v: float) -> str:
    v = float(v)
    if not np.isfinite(v):
        raise ValidationError(f"export: a number of the law is not finite ({v}); the FMU needs finite parameters")
    return float.hex(v)


def _unit(name: str) -> str:
    return "1" if name in ("-", "1") else name


def variables(law: SampledLaw, sample_period: float) -> list[dict[str, object]]:
    """The FMU's scalar variables in value-reference order: name, causality, variability, unit,
    description and (parameters) start value."""
    n, m, k, q = law.n, law.m, law.k, law.q
    su, iu = [_unit(u) for u in law.state_units], [_unit(u) for u in law.input_units]
    cols = ([f"r[{a + 1}]" for a in range(m)] + [f"phi {name}" for name in _basis_names(law)]
            + [f"x[{j + 1}]" for j in range(n)] + ["1 (bias)"] + [f"w[{j + 1}]" for j in range(k)])
    out: list[dict[str, object]] = []

    def add(name, causality, unit="", desc="", start=None, variability=None):
        var = {"name": name, "causality": causality, "unit": unit, "description": desc, "start": start,
               "variability": variability or {"input": "continuous", "parameter": "fixed"}.get(causality, "discrete")}
        out.append(var)

    for i in range(n):
        add(f"x[{i + 1}]", "input", su[i], f"measured state {law.state_names[i]} at the communication point")
    for i in range(n):
        add(f"x_ref[{i + 1}]", "input", su[i], f"state reference of {law.state_names[i]}")
    for a in range(m):
        add(f"u_ref[{a + 1}]", "input", iu[a], f"feed-forward input (reference) of {law.input_names[a]}")
    for j in range(k):
        add(f"w[{j + 1}]", "input", "", f"measured exogenous input {law.exogenous[j]}")
    aug = law.gamma_d is not None
    if aug:
        for a in range(m):
            add(f"u_applied[{a + 1}]", "input", iu[a], f"the input {law.input_names[a]} the actuators applied since the "
                "last communication point (the augmented error adapts on u_applied - u; used when use_u_applied = 1)")
    for a in range(m):
        add(f"u[{a + 1}]", "output", iu[a], f"command {law.input_names[a]}, to hold until the next communication point")
    for i in range(n):
        add(f"x_r[{i + 1}]", "output", su[i], f"reference-model state of {law.state_names[i]}")
    for a in range(m):
        for c in range(q):
            add(f"Theta[{a + 1},{c + 1}]", "local", "", f"estimate of input {law.input_names[a]} on regressor {cols[c]}")
    for i in range(n):
        add(f"e[{i + 1}]", "local", su[i], f"tracking error x - x_r of {law.state_names[i]}"
            + (" (less e_D: the augmented error e_u)" if aug else ""))
    if aug:
        for i in range(n):
            add(f"e_D[{i + 1}]", "local", su[i], f"augmented error's e_D of {law.state_names[i]}")
        for a in range(m):
            for b in range(m):
                add(f"K_D[{a + 1},{b + 1}]", "local", "", f"augmented error's estimate K_D[{a + 1},{b + 1}]")
    if law.l1 is not None:
        for i in range(n):
            add(f"l1_xhat[{i + 1}]", "local", su[i], f"L1 state predictor of {law.state_names[i]}")
        for a in range(m):
            for j in range(n):
                add(f"l1_Theta[{a + 1},{j + 1}]", "local", "", f"L1 estimate Thetahat of input {law.input_names[a]} on "
                    f"x[{j + 1}]")
        for a in range(m):
            add(f"l1_sigma[{a + 1}]", "local", iu[a], f"L1 estimate sigmahat of input {law.input_names[a]}")
        for i in range(n):
            add(f"l1_sigma_full[{i + 1}]", "local", "", f"L1 piecewise law's full sigmahat on state {law.state_names[i]}")
        for a in range(m):
            for c in range(law.l1_order):
                add(f"l1_filter[{a + 1},{c + 1}]", "local", iu[a] if c == 0 else "",
                    f"L1 filter state {c + 1} of input {law.input_names[a]} (state 1 is u_ad)")
    add("sample_period", "parameter", "s", "the sample period the law was designed for: fmi2DoStep takes no other "
        "communication step", sample_period)
    add("rtol", "parameter", "1", "relative tolerance of the reference model's DOPRI5 between calls "
        "(absolute tolerance 1e-2 rtol)", law.rtol)
    add("sigma", "parameter", "1/s", "sigma-modification leakage", law.sigma)
    add("use_x_r0", "parameter", "1", "1: the reference model starts at x_r0; 0: at the first measurement",
        0.0 if law.x_r0 is None else 1.0)
    mats = (("K_r", law.K_r, "command gain: r = K_r x_ref + u_ref [input units per state unit]"),
            ("G", law.G, "adaptation gain Gamma B_r^T P_l [per state unit per second]"),
            ("A_m", law.A_m, "reference model dynamics [1/s]"),
            ("B_m", law.B_m, "reference model input matrix [state units per input unit per second]"),
            ("d_m", law.d_m, "reference model drift [state units per second]"),
            ("E_m", law.E_m, "reference model response to the exogenous inputs [per second]"),
            ("Theta0", law.theta0, "initial estimate"),
            ("mask", law.mask, "1 where the regressor column adapts, 0 where it is fixed"),
            ("Theta_c", law.theta_c, "centre of the leakage"),
            ("x_r0", np.zeros(n) if law.x_r0 is None else law.x_r0,
             "initial reference-model state, used when use_x_r0 = 1 (else the first measurement) [state units]"))
    # the modifications, in the order of law_mrac.c's P_MU .. P_USEUA (each only where the law has it)
    if law.e_mod != 0.0:
        mats += (("e_modification", np.asarray(law.e_mod), "e-modification gain mu: the leakage rate is sigma + "
                  "mu ||G e|| [1/s per unit of G e]"),)
    if law.dead_zone_inv is not None:
        mats += (("dead_zone_inv", law.dead_zone_inv, "inverse 1/e_0 of the dead-zone's error size: no adaptation "
                  "while ||e / e_0|| <= 1 [1/state unit]"),)
    if law.proj_radius is not None:
        mats += (("proj_radius", law.proj_radius, "projection: outer radius of the block's ball around proj_centre "
                  "(0: the block is not projected)"),
                 ("proj_eps", np.asarray(law.proj_eps), "projection: boundary-layer width, in (0, 1]"),
                 ("proj_centre", law.proj_centre, "projection: centre of the balls (the nominal gains)"))
    if law.crm is not None:
        mats += (("crm_L", law.crm, "closed-loop reference model: dx_r/dt = A_m x_r + ... - L (x - x_r) [1/s]"),)
    if aug:
        mats += (("aug_Gamma_D", law.gamma_d, "augmented error: adaptation gain Gamma_D of K_D"),
                 ("aug_B_r", law.B_r, "augmented error: nominal input matrix B_r"),
                 ("aug_P_l_B_r", law.P_l_B_r, "augmented error: P_l B_r"),
                 ("use_u_applied", np.asarray(1.0), "augmented error: 1: the input u_applied is the applied input; "
                  "0: the command is taken as applied (du = 0)"))
    if law.l1 is not None:  # in the order of L1Design.packed (the C code's P_L1 block)
        c, at = np.asarray(law.l1, float), 6
        mats += tuple((name, np.asarray(v), desc) for name, v, desc in zip(
            ("l1_gamma", "l1_theta_max", "l1_sigma_max", "l1_eps", "l1_zeta", "l1_piecewise"), c[:6],
            ("L1 adaptation gain (projection law)", "L1 bound of each row of Thetahat",
             "L1 bound of sigmahat (0: no sigmahat)", "L1 projection boundary layer",
             "L1 filter damping (second order)", "1: piecewise-constant law, 0: projection law")))
        for name, shape, desc in (("l1_omega", (m,), "L1 filter bandwidth per input [rad/s]"),
                                  ("l1_PB", (n, m), "L1 P B_m of the projection law"),
                                  ("l1_B_m", (n, m), "L1 input matrix of the predictor"),
                                  ("l1_pwc_gain", (n, n), "L1 piecewise-constant law's gain -Phi(T_s)^-1 e^{A_m T_s}"),
                                  ("l1_B_pinv", (m, n), "L1 B_m^+"),
                                  ("l1_theta_c", (m, n), "L1 projection centre of Thetahat"),
                                  ("l1_sigma_c", (m,), "L1 projection centre of sigmahat")):
            size = int(np.prod(shape))
            mats += ((name, c[at:at + size].reshape(shape), desc),)
            at += size
        if at != c.size:
            raise AssertionError("export: the L1 constants do not fill their layout")
    for name, arr, desc in mats:
        arr = np.asarray(arr, float)
        if arr.ndim == 0:
            add(name, "parameter", "1" if name == "use_u_applied" else "", desc, float(arr))
            continue
        if arr.ndim == 1:
            for i, v in enumerate(arr):
                unit = su[i] if name == "x_r0" else ("rad/s" if name == "l1_omega" else "")
                if name == "dead_zone_inv":
                    unit = f"1/({su[i]})" if su[i] else ""
                extra = f" (block {('r', 'phi', 'x', 'bias', 'w')[i]})" if name == "proj_radius" else ""
                add(f"{name}[{i + 1}]", "parameter", unit, desc + extra, float(v))
        else:
            for i in range(arr.shape[0]):
                for j in range(arr.shape[1]):
                    extra = f" (regressor {cols[j]})" if name in ("Theta0", "Theta_c", "proj_centre") else ""
                    add(f"{name}[{i + 1},{j + 1}]", "parameter", "", desc + extra, float(arr[i, j]))
    return out


def _basis_names(law: SampledLaw) -> list[str]:
    names = []
    for row in law.plan:
        kind = int(row[0])
        if kind in (1, 2):
            names.append(f"{'sin' if kind == 1 else 'cos'}(x[{int(row[1]) + 1}])")
        elif kind == 3:
            names.append(f"x[{int(row[1]) + 1}]")
        elif kind == 4:
            names.append("1")
        else:
            fs = [f"x[{c}]" if c > 0 else f"abs(x[{-c}])" for c in (int(v) for v in row[1:]) if c != 0]
            names.append("*".join(fs))
    return names


def _guid(law: SampledLaw, sample_period: float, identifier: str) -> str:
    h = hashlib.sha256()
    for arr in (law.K_r, law.G, law.A_m, law.B_m, law.d_m, law.E_m, law.theta0, law.theta_c, law.mask, law.plan,
                np.zeros(0) if law.x_r0 is None else law.x_r0):
        h.update(np.ascontiguousarray(arr).tobytes())
    for arr in (law.dead_zone_inv, law.proj_radius, law.proj_centre, law.crm, law.gamma_d, law.B_r, law.P_l_B_r):
        if arr is not None:
            h.update(np.ascontiguousarray(arr).tobytes())
    h.update(repr((law.sigma, law.rtol, sample_period, identifier, __version__, law.modifications, law.e_mod,
                   law.proj_eps)).encode())
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"


def _source(title: str, defines: list[str], plan: np.ndarray, vs: list[dict[str, object]], guid: str,
            law_file: str) -> str:
    """``template.c`` with the generated header (sizes, plan, tableau, parameters, names) and the law's part."""
    pars = [v["start"] for v in vs if v["causality"] == "parameter"]
    plan = plan if plan.size else np.zeros((1, 4), dtype=np.int64)
    rows = lambda a: ", ".join(_hex(v) for v in np.ravel(a))  # noqa: E731
    header = "\n".join([
        f"/* {title}; adaptive-ies {__version__} */", f'#define GUID "{guid}"', *defines,
        f"static const int PLAN[{plan.shape[0]}][4] = {{" + ", ".join(
            "{" + ", ".join(str(int(v)) for v in row) + "}" for row in plan) + "};",
        "/* Dormand-Prince 5(4) (adaptive_ies.simulation.kernel._A, _C, _E) */",
        "static const double DP_A[7][6] = {" + ", ".join("{" + rows(r) + "}" for r in _kernel._A) + "};",
        "static const double DP_C[7] = {" + rows(_kernel._C) + "};",
        "static const double DP_E[7] = {" + rows(_kernel._E) + "};",
        f"static const double PAR_DEFAULT[{len(pars)}] = {{" + ", ".join(_hex(v) for v in pars) + "};",
        f"static const char *VAR_NAME[{len(vs)}] = {{" + ", ".join(f'"{v["name"]}"' for v in vs) + "};",
    ])
    files = resources.files(__package__)
    code = files.joinpath("template.c").read_text(encoding="utf-8")
    code = code.replace("@@TITLE@@", title).replace("@@HEADER@@", header)
    code = code.replace("@@LAW@@", files.joinpath(law_file).read_text(encoding="utf-8"))
    return code + ("\ntypedef char par_size_check[(sizeof PAR_DEFAULT / sizeof(double) == NPAR) ? 1 : -1];\n"
                   "typedef char var_size_check[(sizeof VAR_NAME / sizeof(char *) == NVR) ? 1 : -1];\n")


def _nz(law: SampledLaw) -> int:
    """The largest state the template's DOPRI5 integrates: the reference model, or x with the L1 states."""
    n, m = law.n, law.m
    return n if law.l1 is None else n + total(L1.states, {"n": n, "m": m, "order": law.l1_order})


def c_source(law: SampledLaw, sample_period: float, identifier: str) -> str:
    """The controller FMU's C source: ``template.c`` with ``law_mrac.c`` and the law's numbers."""
    return _source(f"the sampled direct MRAC {escape(law.name)}, n = {law.n} states, m = {law.m} inputs, "
                   f"p = {law.p} basis features, k = {law.k} exogenous inputs",
                   [f"#define NN {law.n}", f"#define NM {law.m}", f"#define NP {law.p}", f"#define NK {law.k}",
                    f"#define NQ {law.q}", f"#define L1 {int(law.l1 is not None)}", f"#define L1ORD {law.l1_order}",
                    *[f"#define MOD_{key} {int(flag in law.modifications)}" for key, flag in (
                        ("EMOD", "emod"), ("DZ", "deadzone"), ("PROJ", "proj"), ("CRM", "crm"), ("AUG", "aug"))],
                    f"#define NZMAX {_nz(law)}"], law.plan, variables(law, sample_period),
                   _guid(law, sample_period, identifier), "law_mrac.c")


def model_description(law: SampledLaw, sample_period: float, identifier: str, description: str = "") -> str:
    """The controller FMU's ``modelDescription.xml`` (FMI 2.0, co-simulation)."""
    return _description(variables(law, sample_period), _guid(law, sample_period, identifier), identifier,
                        description or law.name, sample_period, feedthrough=True)


def _description(vs: list[dict[str, object]], guid: str, identifier: str, description: str, step: float,
                 feedthrough: bool) -> str:
    units = sorted({str(v["unit"]) for v in vs if v["unit"]})
    inputs = [i + 1 for i, v in enumerate(vs) if v["causality"] == "input"]
    outputs = [i + 1 for i, v in enumerate(vs) if v["causality"] == "output"]
    deps = " ".join(map(str, inputs)) if feedthrough else ""
    stamp = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(identifier)} '
        f'guid="{guid}" description={quoteattr(description)} '
        f'generationTool="adaptive-ies {__version__}" generationDateAndTime="{stamp}" '
        'variableNamingConvention="structured" numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{identifier}" canHandleVariableCommunicationStepSize="false" '
        'canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true" '
        'canBeInstantiatedOnlyOncePerProcess="false" providesDirectionalDerivative="false">',
        f'    <SourceFiles>\n      <File name="{identifier}.c"/>\n    </SourceFiles>',
        '  </CoSimulation>',
        '  <UnitDefinitions>',
        *[f'    <Unit name={quoteattr(u)}/>' for u in units],
        '  </UnitDefinitions>',
        '  <LogCategories>\n    <Category name="logStatusError" description="errors: bad inputs, calls and step sizes"/>'
        '\n  </LogCategories>',
        f'  <DefaultExperiment startTime="0.0" stepSize="{float(step)!r}"/>',
        '  <ModelVariables>',
    ]
    for vr, v in enumerate(vs):
        attrs = f'name={quoteattr(str(v["name"]))} valueReference="{vr}" causality="{v["causality"]}" ' \
                f'variability="{v["variability"]}"'
        if v["causality"] == "parameter":
            attrs += ' initial="exact"'
        if v["causality"] in ("output", "local"):
            attrs += ' initial="calculated"'
        attrs += f' description={quoteattr(str(v["description"]))}'
        real = "<Real"
        if v["unit"]:
            real += f' unit={quoteattr(str(v["unit"]))}'
        if v["causality"] == "input":
            real += ' start="0.0"'
        if v["start"] is not None:
            real += f' start="{float(v["start"])!r}"'
        lines.append(f'    <ScalarVariable {attrs}>\n      {real}/>\n    </ScalarVariable>')
    lines += ['  </ModelVariables>', '  <ModelStructure>', '    <Outputs>',
              *[f'      <Unknown index="{i}" dependencies="{deps}"/>' for i in outputs],
              '    </Outputs>', '    <InitialUnknowns>',
              *[f'      <Unknown index="{i}"/>' for i in outputs],
              '    </InitialUnknowns>', '  </ModelStructure>', '</fmiModelDescription>', '']
    return "\n".join(lines)


def _compiler() -> str:
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)  # type: ignore[return-value]
    raise FMUBuildError("export-fmu: no C compiler found (cc, gcc, clang or $CC); install one (e.g. gcc) to build the FMU")


def export_fmu(law: SampledLaw, out: str | PathLike[str], *, sample_period: float = 1.0,
               identifier: str = "adaptive_ies_mrac", description: str = "") -> Path:
    """Generate, compile and zip the FMU of ``law`` into ``out`` (module docstring); returns the path.

    Parameters
    ----------
    law : SampledLaw
        From :func:`~adaptive_ies.fmu.law.sampled_law`.
    out : path
        The ``.fmu`` file to write (atomically).
    sample_period : float
        The communication step the law is designed for [s]; other steps are FMI errors.
    identifier : str
        The model identifier (a C identifier): the binary's and the source's file name.
    description : str
        The model description's ``description``.

    Raises
    ------
    ValidationError
        A non-positive sample period, an identifier that is not a C identifier, non-finite numbers.
    FMUBuildError
        No C compiler, or the code did not compile (the compiler's first line of error).
    """
    if not (isinstance(sample_period, (int, float)) and np.isfinite(sample_period) and sample_period > 0):
        raise ValidationError(f"sample_period: expected a number > 0 [s], got {sample_period!r}")
    if not (identifier.isidentifier() and identifier.isascii()):
        raise ValidationError(f"identifier: expected a C identifier (letters, digits, _), got {identifier!r}")
    src = c_source(law, float(sample_period), identifier)
    xml = model_description(law, float(sample_period), identifier, description)
    return _build(Path(out), identifier, src, xml, _documentation(law, sample_period, identifier))


def _build(out: Path, identifier: str, src: str, xml: str, doc: str) -> Path:
    """Compile ``src`` for linux64 and zip the FMU into ``out`` (atomically)."""
    cc = _compiler()
    with tempfile.TemporaryDirectory() as tmp:
        c_file, so = Path(tmp) / f"{identifier}.c", Path(tmp) / f"{identifier}.so"
        c_file.write_text(src, encoding="utf-8")
        proc = subprocess.run([cc, *CFLAGS, "-o", str(so), str(c_file), "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            first = next((ln for ln in proc.stderr.splitlines() if "error" in ln), proc.stderr.strip()[:200])
            raise FMUBuildError(f"export-fmu: the C compiler failed: {first}")
        part = out.with_name(out.name + ".part")
        out.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", xml)
            zf.write(so, f"binaries/linux64/{identifier}.so")
            zf.writestr(f"sources/{identifier}.c", src)
            zf.writestr("documentation/index.html", doc)
        os.replace(part, out)
    return out


def plant_variables(plant: Plant, x0: np.ndarray, rtol: float, atol: float) -> list[dict[str, object]]:
    """The plant FMU's scalar variables in value-reference order (see :func:`variables`)."""
    nom = plant.nominal
    n, m = plant.n_states, plant.n_inputs
    su = [_unit(u) for u in (getattr(nom, "state_units", ()) or ("",) * n)]
    iu = [_unit(u) for u in (getattr(nom, "input_units", ()) or ("",) * m)]
    sn, inn = nom.state_names, nom.input_names
    out: list[dict[str, object]] = []

    def add(name, causality, unit, desc, start=None):
        out.append({"name": name, "causality": causality, "unit": unit, "description": desc, "start": start,
                    "variability": {"input": "continuous", "parameter": "fixed"}.get(causality, "continuous")})

    for a in range(m):
        add(f"u[{a + 1}]", "input", iu[a], f"input {inn[a]}, held over the communication step")
    for i in range(n):
        add(f"x[{i + 1}]", "output", su[i], f"state {sn[i]}")
    add("rtol", "parameter", "1", "relative tolerance of the DOPRI5 over each communication step", rtol)
    add("atol", "parameter", "", "absolute tolerance of the DOPRI5 [state units]", atol)
    BrTh = plant.nominal.B @ plant.theta_nl if plant.has_nonlinearity else np.zeros((n, plant.basis.size))
    for name, arr, desc in (("A", plant.model.A, "plant dynamics [1/s]"), ("B", plant.model.B, "plant input matrix"),
                            ("D", plant.model.D, "plant drift [state units per second]"),
                            ("BrTheta", BrTh, "matched nonlinearity B_r theta_nl on the basis phi(x)"),
                            ("x0", x0, "initial state [state units]")):
        arr = np.asarray(arr, float)
        if arr.ndim == 1:
            for i, v in enumerate(arr):
                add(f"{name}[{i + 1}]", "parameter", su[i] if name == "x0" else "", desc, float(v))
        else:
            for i in range(arr.shape[0]):
                for j in range(arr.shape[1]):
                    add(f"{name}[{i + 1},{j + 1}]", "parameter", "", desc, float(arr[i, j]))
    return out


def export_plant_fmu(plant: Plant, out: str | PathLike[str], *, x0: Any, rtol: float = 1e-10, atol: float = 1e-12,
                     identifier: str = "adaptive_ies_plant", description: str = "") -> Path:
    """Write ``plant`` as an FMI 2.0 co-simulation FMU: the input held over each communication step, the
    state integrated by the DOPRI5 of :class:`~adaptive_ies.online.sampled.PlantStepper` (same
    tolerances by default), output the state. For closing the loop around the controller FMU.

    Parameters
    ----------
    plant : Plant
        A plant without exogenous inputs or a disturbance ``d(t)``, its basis compiled features only.
    out : path
        The ``.fmu`` to write.
    x0 : array_like (n,)
        Initial state [state units] (the parameter ``x0``'s default).
    rtol, atol : float
        Tolerances of the integration over each step.

    Raises
    ------
    ValidationError
        A plant with exogenous inputs, a disturbance or Python-evaluated features; a bad ``x0``.
    """
    from ..simulation.loop import basis_plan

    if not isinstance(plant, Plant):
        raise ValidationError(f"export: expected a Plant, got {type(plant).__name__}")
    if plant.n_exogenous or plant.disturbance is not None:
        raise ValidationError("export: the plant FMU takes plants without exogenous inputs or a disturbance d(t)")
    plan = basis_plan(plant.basis)
    if plant.has_nonlinearity and np.any(plan[:, 0] < 1):
        raise ValidationError("export: the plant's basis has features evaluated in Python; the FMU takes compiled ones")
    n, m = plant.n_states, plant.n_inputs
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (n,) or not np.all(np.isfinite(x0)):
        raise ValidationError(f"x0: expected {n} finite numbers")
    if not (identifier.isidentifier() and identifier.isascii()):
        raise ValidationError(f"identifier: expected a C identifier (letters, digits, _), got {identifier!r}")
    vs = plant_variables(plant, x0, float(rtol), float(atol))
    h = hashlib.sha256(repr([(v["name"], v["start"]) for v in vs]).encode() + identifier.encode())
    guid = "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"
    src = _source(f"the plant {escape(plant.name)}, n = {n} states, m = {m} inputs",
                  [f"#define NN {n}", f"#define NM {m}", f"#define NP {plant.basis.size}",
                   f"#define HAS_NL {int(plant.has_nonlinearity)}", f"#define NZMAX {n}"], plan, vs, guid, "law_plant.c")
    xml = _description(vs, guid, identifier, description or plant.name, 1.0, feedthrough=False)
    doc = (f"<html><body><h1>{escape(plant.name)}</h1><p>Plant FMU of adaptive-ies {__version__}: set u, "
           "call fmi2DoStep(t, h) (the input held over [t, t + h]), read x.</p></body></html>")
    return _build(Path(out), identifier, src, xml, doc)


def _documentation(law: SampledLaw, sample_period: float, identifier: str) -> str:
    rows = "\n".join(f"<tr><td>{vr}</td><td>{escape(str(v['name']))}</td><td>{v['causality']}</td>"
                     f"<td>{escape(str(v['unit']))}</td><td>{escape(str(v['description']))}</td></tr>"
                     for vr, v in enumerate(variables(law, sample_period)))
    return (f"<html><head><title>{identifier}</title></head><body><h1>{escape(law.name)}: sampled direct MRAC</h1>"
            f"<p>FMI 2.0 co-simulation, generated by adaptive-ies {__version__}. At each communication point set the "
            f"inputs, read <code>u</code> (direct feedthrough) and call <code>fmi2DoStep(t, {sample_period!r})</code>; "
            "hold <code>u</code> until the next point. Non-finite inputs, other step sizes and unknown value "
            "references are FMI errors with a log message. Build the source elsewhere with "
            f"<code>cc {' '.join(CFLAGS)} -o {identifier}.so {identifier}.c -lm</code>.</p>"
            f"<table border='1'><tr><th>vr</th><th>name</th><th>causality</th><th>unit</th><th>description</th></tr>"
            f"{rows}</table></body></html>")
