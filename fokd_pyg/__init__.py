"""fokd_pyg: map-to-mapless knowledge distillation for trajectory prediction on PyG.

Scenes (:mod:`fokd_pyg.scene`) from any source (:mod:`fokd_pyg.data`) become
heterogeneous graphs (:mod:`fokd_pyg.graph`) with ``agent``, ``lane`` and ``proxy``
nodes; backbones (:mod:`fokd_pyg.nn`) expose named feature taps; :mod:`fokd_pyg.distill`
trains a mapless student from a map-based teacher; ``fokd`` is the command line.
"""

__version__ = "0.1.0"
