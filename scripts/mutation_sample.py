"""Sampled mutation check of one pprobot_model module (evidence for the test suite; not in CI).

Usage: .venv/bin/python scripts/mutation_sample.py TREE MODULE TESTFILE N SEED OUT.json

TREE is a *copy* of the repository (``git archive HEAD | tar -x -C TREE``): its
src/pprobot_model/pprobot_model/MODULE.py is mutated in place, one mutant at a time, and
TESTFILE (relative to TREE) runs against it with ``pytest -x -q -p no:randomly`` and
PYTHONPATH=TREE/src/pprobot_model (90 s cap per mutant; a timeout counts as killed).  The
mutants are mutmut 2.5.1's (``pip install mutmut==2.5.1`` into .venv; deliberately not in
requirements.lock); N of them are drawn with ``random.Random(SEED)`` (N < 0: all), so the same
N and SEED pick the same mutants before and after a change of the tests.  Writes
``{'module', 'total', 'sampled', 'results': [{index, line_number, status, diff, s}]}``.
"""
import difflib
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

from mutmut import Context, RelativeMutationID, list_mutations, mutate


def main(tree, module, testfile, n, seed, out):
    tree = Path(tree).resolve()
    if tree == Path(__file__).resolve().parents[1]:
        sys.exit('mutation_sample: TREE must be a copy, not this repository')
    src = tree / 'src/pprobot_model/pprobot_model' / f'{module}.py'
    original = src.read_text()
    ids = list_mutations(Context(source=original, filename=str(src)))
    print(module, 'mutants', len(ids), flush=True)
    rng = random.Random(seed)
    chosen = list(range(len(ids))) if n < 0 or n >= len(ids) else sorted(rng.sample(range(len(ids)), n))
    env = dict(os.environ, PYTHONPATH=str(tree / 'src/pprobot_model'), PYTHONDONTWRITEBYTECODE='1')
    cmd = [sys.executable, '-m', 'pytest', '-x', '-q', '-p', 'no:randomly', '-p', 'no:cacheprovider', testfile]
    results = []
    try:
        for j in chosen:
            mid = ids[j]
            ctx = Context(source=original, filename=str(src),
                          mutation_id=RelativeMutationID(mid.line, mid.index, mid.line_number, filename=str(src)))
            mutated, _ = mutate(ctx)
            diff = [line for line in difflib.unified_diff(original.splitlines(), mutated.splitlines(), lineterm='', n=0)
                    if line[:1] in '+-' and line[:3] not in ('---', '+++')]
            src.write_text(mutated)
            t0 = time.time()
            try:
                rc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, timeout=90).returncode
                status = 'survived' if rc == 0 else 'killed'
            except subprocess.TimeoutExpired:
                status = 'timeout'
            finally:
                src.write_text(original)
            results.append({'index': j, 'line_number': mid.line_number + 1, 'status': status, 'diff': diff,
                            's': round(time.time() - t0, 1)})
            print(j, mid.line_number + 1, status, diff, flush=True)
    finally:
        src.write_text(original)
        Path(out).write_text(json.dumps({'module': module, 'total': len(ids), 'sampled': len(chosen),
                                         'results': results}, indent=1))


if __name__ == '__main__':
    if len(sys.argv) != 7:
        sys.exit(__doc__)
    a = sys.argv[1:]
    main(a[0], a[1], a[2], int(a[3]), int(a[4]), a[5])
