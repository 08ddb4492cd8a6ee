"""The "Environment" section: the machine and software the runs were made on."""
from __future__ import annotations

from bench.report.cells import md_table
from bench.report.drawing import _Context


def section_environment(c: _Context) -> str:
    """The machine and software the runs were made on."""
    from bench.environment import summary_rows

    env = c.store.environment()
    md = ["## Environment\n"]
    client = env.get("client") or {}
    if not client:
        return "\n".join(md + ["No environment.json in this store.\n"])
    md.append(f"Executor: {env.get('executor', '?')}.\n")
    md.append(md_table(["", ""], [list(r) for r in summary_rows(client)]))
    workers = env.get("workers") or {}
    if workers and isinstance(workers, dict):
        wrows = [[addr, w.get("host", ""), w.get("cpu_model", ""), w.get("cpu_count", ""),
                  ", ".join(f"{k}={v}" for k, v in (w.get("thread_env") or {}).items() if v)]
                 for addr, w in workers.items() if isinstance(w, dict)]
        if wrows:
            md.append("\nDask workers:\n\n" + md_table(["worker", "host", "CPU", "cores", "thread variables"], wrows))
    if len(c.df) and "wall_time" in c.df:
        cpu = (f" (CPU time of the runs' processes: {c.df['cpu_time'].astype(float).sum():.1f} s)"
               if "cpu_time" in c.df else "")
        md.append(f"\nSum of run wall times: {c.df['wall_time'].astype(float).sum():.1f} s{cpu}.")
    return "\n".join(md) + "\n"
