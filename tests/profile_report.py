"""Sum up a JAXTELE_TEST_PROFILE folder (see conftest.py): compile seconds per file, per test and per
jitted function, CPU seconds per file and per test (a test's module fixtures counted in the first
test that uses them), the largest first. python tests/profile_report.py DIR [N]"""

import collections
import json
import pathlib
import sys


def main(folder, n=30):
    rows = [json.loads(line) for f in pathlib.Path(folder).glob("*.jsonl") for line in open(f)]
    compiles = [r for r in rows if r["event"] == "backend_compile_duration"]
    for title, key in (
        ("file", lambda r: r["test"].split("::")[0]),
        ("test", lambda r: r["test"]),
        ("function", lambda r: r["fun"]),
    ):
        total, count = collections.Counter(), collections.Counter()
        for r in compiles:
            total[key(r)] += r["s"]
            count[key(r)] += 1
        print(f"\n# backend compile seconds per {title} (total {sum(total.values()):.0f} s, {len(compiles)} compiles)")
        for k, s in total.most_common(n):
            print(f"{s:8.1f} {count[k]:5d}  {k}")
    for title, key in (("file", lambda r: r["test"].split("::")[0]), ("test", lambda r: r["test"])):
        cpu = collections.Counter()
        for r in rows:
            if r["event"] == "test_cpu":
                cpu[key(r)] += r["s"]
        print(f"\n# CPU seconds per {title}, fixtures included (total {sum(cpu.values()):.0f} s)")
        for k, s in cpu.most_common(n):
            print(f"{s:8.1f}  {k}")
    other = collections.Counter()
    for r in rows:
        other[r["event"]] += r["s"]
    print("\n# all events, seconds:", {k: round(v) for k, v in other.items()})


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 30)
