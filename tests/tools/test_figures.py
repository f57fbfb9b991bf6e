"""pprobot_tools.figures: figures saved without pyplot."""
import subprocess
import sys

import numpy as np
from PIL import Image

from pprobot_tools.figures import subplots


def test_a_figure_saves_a_png_of_its_size_and_draws_what_was_plotted(tmp_path):
    fig, axes = subplots(1, 2, figsize=(4, 2), sharey=True)
    assert len(axes) == 2 and axes[0].get_shared_y_axes().joined(axes[0], axes[1])
    axes[0].plot([0, 1], [0, 1], color='red', lw=8)
    fig.savefig(tmp_path / 'f.png', dpi=50)
    img = np.asarray(Image.open(tmp_path / 'f.png').convert('RGB'))
    assert img.shape == (100, 200, 3)
    red = (img[..., 0] > 200) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red[:, :100].sum() > 50 and red[:, 100:].sum() == 0     # the line, in the first axes only


def test_making_and_saving_a_figure_never_imports_pyplot(tmp_path):
    code = ('import sys\n'
            'from pprobot_tools.figures import subplots\n'
            'fig, ax = subplots()\n'
            'ax.plot([0, 1])\n'
            f'fig.savefig({str(tmp_path / "g.png")!r})\n'
            'assert "matplotlib.pyplot" not in sys.modules\n'
            'print("ok")')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'ok' and (tmp_path / 'g.png').stat().st_size > 0
