"""Workbooks of the shapes laboratories hand over, built from a Model-Cu simulation (so that every imported
value has a known answer): header blocks of several layouts, a stage table, several sheets, a bracketed note
in a name, a units row with a date-time format, a blank row before the records, total stresses with a back
pressure, a record of several stages with a stage-number column.
"""

from __future__ import annotations

import datetime as dt

import numpy as np

from triaxds.models import ModelCu

BACK = 200.0  # back pressure [kPa]
CELL = 300.0  # total cell pressure [kPa]: sigma_3' = 100 kPa at the start of shearing
START = dt.datetime(2009, 1, 21, 11, 16, 26)


def simulated(drainage="drained", e0=0.70, n=60, eps_max=0.2):
    """A Model-Cu test (Hostun sand, Table 3) at sigma_3' = CELL - BACK, every ``n``-th of 600 increments."""
    out = ModelCu.from_preset("hostun").integrate_batch(
        drainage, Cu=2.5, confinement=CELL - BACK, e0=e0, eps_max=eps_max, n_increments=600
    )
    step = max(1, 600 // n)
    return {k: np.asarray(out[k][0][::step], float) for k in ("eps_a", "eps_v", "q", "p", "u")}


def _records(t, seconds_per_row=30.0):
    """Rows of the shearing records: date-time, total axial stress, pore pressure (back pressure included),
    cell pressure, axial and volumetric strain [%]."""
    rows = []
    for k in range(len(t["eps_a"])):
        u = BACK + t["u"][k]
        rows.append(
            [
                START + dt.timedelta(seconds=seconds_per_row * k),
                CELL + t["q"][k],
                u,
                CELL,
                100 * t["eps_a"][k],
                100 * t["eps_v"][k],
            ]
        )
    return rows


def lab_workbook(path, t, *, e0_initial="0.80", volumes=(86875.0, 85586.0, 80971.0), note="u [inf]"):
    """Three sheets (``1st page``, ``Consolidation``, ``Data``); the data sheet has a header block of
    ``key [unit]:`` cells with their values in the next cell, two pairs side by side, a stage table (groups f,
    H, V; stages Initial, end sat., end cons.; a units row), then the names row (a bracketed note in the pore
    pressure's name), a units row with a date-time format, a blank row and the records.  ``e0_initial=None``
    leaves the e0 cell blank."""
    import openpyxl

    book = openpyxl.Workbook()
    first = book.active
    first.title = "1st page"
    first.append(["Triaxial Test CID"])
    first.append([])
    first.append(["Test", "s'i", "e0"])
    first.append(["", "[kPa]", "[ - ]"])
    first.append(["T1", 100, 0.8])
    names = ["Date and time", "s ax", note, "s rad", "e ax", "e vol", "temp"]
    units = ["[dd/mm/aa hh:mm:ss]", "[kPa]", "[kPa]", "[kPa]", "[%]", "[%]", "[°C]"]
    cons = book.create_sheet("Consolidation")
    cons.append(["Triaxial Test CID - consolidation"])
    cons.append(names)
    cons.append(units)
    for k in range(5):  # an isotropic consolidation record: the same names, no shearing
        cons.append([START - dt.timedelta(hours=5 - k), CELL, BACK, CELL, 0.3 * k, 0.9 * k, 23.0])
    data = book.create_sheet("Data")
    data.append(["Triaxial Test CID  -  "])
    data.append(["Project X"])
    data.append(["Sample 1"])
    data.append([])
    data.append(["Ho [mm]:", 76.2, None, "wL [%]:", 31.6])
    data.append(["Do [mm]:", 38.1, None, "PI [%]:", 9.8])
    data.append(["Gs [-]:", 2.65])
    data.append(["w0 [%]:", 29.5])
    data.append(["e0 [-]:", None if e0_initial is None else float(e0_initial)])
    data.append([])
    data.append(["f", None, None, "H", None, None, "V"])
    data.append(["Initial", "end\nsat.", "end\ncons."] * 3)
    data.append(["[mm]"] * 6 + ["[mm3]"] * 3)
    data.append([38.1, 38.0, 37.4, 76.2, 75.9, 73.7, *volumes])
    data.append([])
    data.append([])
    data.append(names)
    data.append(units)
    data.append([])
    for row in _records(t):
        data.append([*row, 23.1])
    book.save(path)
    return path


def one_cell_pairs_workbook(path, t, *, e0_cell="e0 [-]: 0.70"):
    """One sheet; the header block writes ``key [unit]: value`` in one cell, two side by side in a row; the
    names carry their units in parentheses (no units row); strains as fractions."""
    import openpyxl

    book = openpyxl.Workbook()
    sh = book.active
    sh.title = "Shear"
    sh.append(["Lab Y, triaxial compression"])
    sh.append(["Ho [mm]: 100", None, "Do [mm]: 50"])
    sh.append([e0_cell, None, "Gs [-]: 2.65"])
    sh.append([])
    sh.append(["Axial strain (-)", "q (kPa)", "p' (kPa)", "Volumetric strain (-)"])
    for k in range(len(t["eps_a"])):
        sh.append([t["eps_a"][k], t["q"][k], t["p"][k], t["eps_v"][k]])
    book.save(path)
    return path


def staged_workbook(path, t, *, e0_initial=0.80, eps_a_cons=0.01, eps_v_cons=0.03):
    """One sheet with a ``Stage Number`` column: stage 1 an isotropic consolidation (axial strain to
    ``eps_a_cons``, volumetric to ``eps_v_cons``), stage 2 the shearing; strains cumulative from the start
    of the test (as GDS records them), measured on the initial dimensions; a header of key / value cells."""
    import openpyxl

    book = openpyxl.Workbook()
    sh = book.active
    sh.title = "Rawdata"
    sh.append(["Initial Height (mm)", 100])
    sh.append(["Initial Diameter (mm)", 50])
    sh.append(["Initial void ratio:", e0_initial])
    sh.append(["Specific Gravity:"])
    sh.append(["Start of Repeated Data"])
    sh.append(
        [
            "Stage Number",
            "Time since start of test",
            "Axial Strain",
            "Volumetric Strain",
            "Deviator Stress",
            "Eff. Cambridge p'",
        ]
    )
    for k in range(5):
        f = k / 4
        sh.append([1, 60.0 * k, 100 * eps_a_cons * f, 100 * eps_v_cons * f, 0.0, 100.0])
    for k in range(len(t["eps_a"])):
        # a strain of the shearing, referred to the stage's start, is (eps - eps0)/(1 - eps0) of the cumulative one
        ea = eps_a_cons + t["eps_a"][k] * (1 - eps_a_cons)
        ev = eps_v_cons + t["eps_v"][k] * (1 - eps_v_cons)
        sh.append([2, 300.0 + 30.0 * k, 100 * ea, 100 * ev, t["q"][k], t["p"][k]])
    book.save(path)
    return path
