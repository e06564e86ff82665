"""Pictures of feature fields (DESIGN §3.1 ``sparsedff viz``; issue 7).

* :mod:`~sparsedff.viz.colors` — joint PCA colours of feature sets, similarity colours.
* :mod:`~sparsedff.viz.render` — offscreen matplotlib images of coloured point clouds.
* :mod:`~sparsedff.viz.field` — ``sparsedff viz field``: raw against refined features, before
  against after pruning, and the similarity of every target point to the demo region.
"""

from sparsedff.viz.colors import pca_colors, similarity_colors
from sparsedff.viz.render import cloud_image, grid

__all__ = ["cloud_image", "grid", "pca_colors", "similarity_colors"]
