"""The stages of a run, each a function with explicit inputs and outputs.

frames (:mod:`.film`) → channel masks, made once on the image and on the grid
(:mod:`.masks`) → pressure and DIC trackers of one py-pde run (:mod:`.pressure`,
:mod:`.dic`, driven by :mod:`.simulate`) → fields derived from the stored files
(:mod:`.derived`: profiles, rheology, patterns) → report (:mod:`.report`: figures
and the comparison with a virtual experiment's truth, both from the stored files).
"""
