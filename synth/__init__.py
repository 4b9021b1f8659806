"""The generator (no torch): shape and material -> rigid-body physics -> modal sound -> video -> datasets.

Stages, each a sub-package: :mod:`.geometry`, :mod:`.physics`, :mod:`.sound`, :mod:`.image`, :mod:`.dataset`.
Shared by every stage at this level: :mod:`.materials`, :mod:`.presets`, :mod:`.config`, :mod:`.cache`,
:mod:`.errors`.
"""
