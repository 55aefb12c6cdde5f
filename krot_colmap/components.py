"""Connected components of the image-point graph of a problem.

Images and points are the nodes, observations the edges.  Parts that share no
point have no common scale or position: each is a separate problem.
"""

from __future__ import annotations

import numpy as np

from .problem import Problem


def component_labels(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Label every image and point with its connected component.

    Components are numbered by decreasing number of observations, then
    decreasing number of images, then smallest image index, so that
    component 0 is the largest and the numbering is deterministic.

    Returns
    -------
    image_label : (n_images,) int64.  point_label : (n_points,) int64.
    """
    p = problem
    n_img = p.n_images
    u = p.obs_image
    v = p.obs_point + n_img
    label = np.arange(n_img + p.n_points, dtype=np.int64)
    while True:
        lu, lv = label[u], label[v]
        if np.array_equal(lu, lv):
            break
        low = np.minimum(lu, lv)
        np.minimum.at(label, lu, low)  # hook both roots onto the smaller one
        np.minimum.at(label, lv, low)
        while True:  # pointer jumping to the roots
            nxt = label[label]
            if np.array_equal(nxt, label):
                break
            label = nxt
    roots, comp = np.unique(label, return_inverse=True)
    n_obs = np.bincount(comp[u], minlength=roots.size)
    n_images = np.bincount(comp[:n_img], minlength=roots.size)
    first_image = np.full(roots.size, n_img, dtype=np.int64)
    np.minimum.at(first_image, comp[:n_img], np.arange(n_img))
    order = np.lexsort((first_image, -n_images, -n_obs))
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    comp = rank[comp]
    return comp[:n_img].astype(np.int64), comp[n_img:].astype(np.int64)
