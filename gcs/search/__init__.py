"""Search: find and localise the people and objects in the building from the mapping data.

The method (``docs/ARCHITECTURE.md``, "Search"): subtract the known structure from the
world-frame cloud (:mod:`gcs.search.structure`), cluster what is left (open3d DBSCAN),
classify each cluster by the size of its oriented box against the known target models and
place it using the view directions to complete half-seen objects (:mod:`gcs.search.detect`),
then fuse detections across UAVs and passes into tracks with a confidence
(:mod:`gcs.search.fusion`), live while scans stream in (:mod:`gcs.search.live`) and again
on the final merged map. Runtime code only: the simulator is used only by the evaluation
(:mod:`gcs.search.evaluate`).
"""
