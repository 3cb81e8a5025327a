# %% [markdown]
# # A scene's layers from Python
#
# Renders two frames of the Cornell box at 4 samples per pixel, the bits
# `sppkit render` writes for the same settings, and plots each layer of the
# first. Runs cell by cell in Jupyter or VS Code, or as a script from the
# repository's root (`python3 examples/render_layers.py layers.png` saves
# the figure).
#
#     pip install ./python matplotlib

# %%
import sys

import matplotlib.pyplot as plt
import numpy as np

import sppkit

layers = sppkit.render("scenes/cornell-box", width=128, height=128, spp=4, seed=1, frames=range(0, 2),
                       progress=lambda done, total: print(f"frame {done}/{total}"))
{name: array.shape for name, array in layers.items()}

# %%
# Radiance is unbounded: Reinhard's x / (1 + x) shows it, as the study's
# metrics see it. Normals are in [-1, 1].
shown = {
    "colour (Reinhard)": layers["color"][0] / (1 + layers["color"][0]),
    "albedo": layers["albedo"][0],
    "normal": layers["normal"][0] * 0.5 + 0.5,
    "depth": layers["depth"][0],
}
figure, axes = plt.subplots(1, len(shown), figsize=(4 * len(shown), 4))
for axis, (name, image) in zip(axes, shown.items()):
    axis.imshow(np.clip(image, 0, 1) if image.ndim == 3 else image, cmap="viridis")
    axis.set_title(name)
    axis.axis("off")
if sys.argv[-1].endswith(".png"):
    figure.savefig(sys.argv[-1], bbox_inches="tight")
plt.show()

# %%
# The de-modulated colour a denoiser trains on: radiance / (albedo + 0.01).
demodulated = sppkit.demodulate(layers["color"], layers["albedo"])
print(f"mean radiance {layers['color'].mean():.3f}, mean de-modulated {demodulated.mean():.3f}")
