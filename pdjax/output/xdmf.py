"""An XDMF description of a pdjax output file, for ParaView and VisIt: ``pdjax export run.h5``.

Peridynamics users look at results in ParaView; it opens HDF5 through XDMF, an XML file that says
which datasets hold the mesh and its fields.  `write_xdmf` writes ``run.xdmf`` beside ``run.h5``: a
temporal collection with one grid per frame, each a cloud of the nodes (a Polyvertex topology) whose
geometry is that frame's row of ``particles/target/position/value`` (an XDMF hyperslab into the .h5:
nothing is copied), with point data ``damage``, ``velocity``, ``displacement`` (position minus
reference position, an XDMF function of the two datasets), ``clamped`` (1 for a held node; written
inline, since XDMF reads no HDF5 boolean) and, where the run followed it, ``peak_deflection`` (each
node's largest deflection so far, `pdjax.deflection`).  The .h5 is named relative to the .xdmf, so the two move
together.  It describes the frames the file holds when it is written: export again after a run goes on.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from pdjax.output.h5md import GROUP, complete_frames, open_file, particles_group, reading

_P = f"/particles/{GROUP}"


def _hdf(ref: str, dataset: str, dims: str, precision: int = 8) -> str:
    return (f'<DataItem Dimensions="{dims}" NumberType="Float" Precision="{precision}" Format="HDF">'
            f"{ref}:{dataset}</DataItem>")


def _row(ref: str, dataset: str, k: int, frames: int, n: int, width: int) -> str:
    """Frame ``k`` of the series ``dataset`` [frames, n(, width)] as an XDMF hyperslab."""
    if width == 1:
        start, count, dims, full = f"{k} 0", f"1 {n}", f"{n}", f"{frames} {n}"
        size = 2
    else:
        start, count, dims, full = f"{k} 0 0", f"1 {n} {width}", f"{n} {width}", f"{frames} {n} {width}"
        size = 3
    stride = " ".join(["1"] * size)
    return (f'<DataItem ItemType="HyperSlab" Dimensions="{dims}" Type="HyperSlab">'
            f'<DataItem Dimensions="3 {size}" Format="XML">{start} {stride} {count}</DataItem>'
            f"{_hdf(ref, dataset, full)}</DataItem>")


def _grid(ref: str, k: int, time: float, frames: int, n: int, clamped: str, followed: bool) -> str:
    pos = _row(ref, f"{_P}/position/value", k, frames, n, 3)
    displacement = (f'<DataItem ItemType="Function" Function="$0 - $1" Dimensions="{n} 3">{pos}'
                    f'{_hdf(ref, f"{_P}/reference_position", f"{n} 3")}</DataItem>')
    fields = [("damage", "Scalar", _row(ref, f"{_P}/damage/value", k, frames, n, 1)),
              ("velocity", "Vector", _row(ref, f"{_P}/velocity/value", k, frames, n, 3)),
              ("displacement", "Vector", displacement), ("clamped", "Scalar", clamped)]
    if followed:  # the deflection followed at every step (pdjax.deflection): each node's peak so far
        fields.append(("peak_deflection", "Scalar", _row(ref, f"{_P}/peak_deflection/value", k, frames, n, 1)))
    attrs = "".join(f'<Attribute Name="{name}" AttributeType="{kind}" Center="Node">{item}</Attribute>'
                    for name, kind, item in fields)
    return (f'<Grid Name="frame {k}" GridType="Uniform"><Time Value="{time!r}"/>'
            f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>'
            f'<Geometry GeometryType="XYZ">{pos}</Geometry>{attrs}</Grid>\n')


def xdmf_text(h5: str | Path, ref: str) -> str:
    """The XDMF document of the output file ``h5``, naming it ``ref`` (as the .xdmf will find it)."""
    with open_file(h5) as f, reading(h5):
        p = particles_group(f, h5)
        frames = complete_frames(p, h5)
        if frames == 0:
            raise ValueError(f"{h5}: has no frame yet (the run is compiling, or was stopped before its first "
                             "frame); export it once it has one")
        times = np.asarray(p["position/time"][:frames], float)
        n = int(p["reference_position"].shape[0])
        held = np.asarray(p["clamped"][()], bool).astype(np.int8)
        followed = "peak_deflection" in p
    clamped = (f'<DataItem Name="clamped" Dimensions="{n}" NumberType="Char" Precision="1" Format="XML">'
               f'{" ".join(map(str, held))}</DataItem>\n')
    same = f'<DataItem Reference="XML" Dimensions="{n}">/Xdmf/Domain/DataItem[@Name="clamped"]</DataItem>'  # once
    grids = "".join(_grid(ref, k, float(times[k]), frames, n, same, followed) for k in range(frames))
    return ('<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n<Xdmf Version="2.0">\n<Domain>\n'
            f'{clamped}<Grid Name={quoteattr(GROUP)} GridType="Collection" CollectionType="Temporal">\n{grids}'
            "</Grid>\n</Domain>\n</Xdmf>\n")


def write_xdmf(h5: str | Path, xdmf: str | Path | None = None) -> Path:
    """Write the XDMF description of ``h5`` to ``xdmf`` (default: beside it, ending .xdmf) and return
    its path; written whole to a temporary name first, so a reader never sees half of it."""
    h5 = Path(h5)
    out = Path(xdmf) if xdmf is not None else h5.with_suffix(".xdmf")
    ref = os.path.relpath(os.path.abspath(h5), os.path.dirname(os.path.abspath(out)))
    text = xdmf_text(h5, ref)
    tmp = out.with_name(f".{out.name}.writing.{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, out)
    return out
