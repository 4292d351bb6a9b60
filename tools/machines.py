"""The machines that made the runs of a results folder, from their run.json files (not from memory).

    python tools/machines.py results/grid results/baselines results/bodies

For each folder: how many runs each CPU made, by run.json's ``numerics.cpu`` (vendor, model, its AVX-512 flag;
family, model number and stepping where the run recorded them) or, for runs made before pemj recorded its
numerics, ``update_path.cpu``. A run resumed on another machine counts under the machine of its record.
"""

from __future__ import annotations

import collections
import json
import sys
from pathlib import Path


def machine_of(info: dict) -> str:
    cpu = (info.get("numerics") or {}).get("cpu") or {}
    if cpu:
        isa = cpu.get("isa") or []
        flag = "AVX-512" if any(name.startswith("avx512") for name in isa) else "AVX2, no AVX-512"
        detail = ", ".join(f"{key} {cpu[key]}" for key in ("family", "model_number", "stepping") if key in cpu)
        return f"{cpu.get('vendor', '?')} {cpu.get('model', '?')} ({flag}{'; ' + detail if detail else ''})"
    path_cpu = (info.get("update_path") or {}).get("cpu")
    return f"{path_cpu} (recorded before pemj recorded its numerics)" if path_cpu else "not recorded"


def main(folders: list[str]) -> int:
    for folder in folders:
        counts = collections.Counter(machine_of(json.loads(path.read_text()))
                                     for path in sorted(Path(folder).rglob("run.json")))
        print(f"{folder}: {sum(counts.values())} runs")
        for machine, count in counts.most_common():
            print(f"  {count:4d}  {machine}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
