"""Studies that reproduce published results through the whole pipeline.

``table1``   the paper's simulation study (Table 1) and the noisy holdout joint
``figures``  the demo report: the paper's Figs. 1, 2, 4 and 10 reproduced
``silverbox`` the Silverbox benchmark (Wigren & Schoukens): data split, fits, free runs
"""
