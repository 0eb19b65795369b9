"""The pattern SVM of paper 001 as a scikit-learn SVC that can be stored as data.

scikit-learn's :class:`~sklearn.svm.SVC` keeps its fitted machine in private attributes laid
out for libsvm (``_dual_coef_``, ``_n_support``, ``_probA``...), which change between releases;
rebuilding one from those would break with the next scikit-learn. :class:`PatternSVC` keeps
instead the samples it was fitted on (``fit_X_``, ``fit_y_``), so that a stored SVM is its
hyper-parameters and training samples, and loading it fits it again. libsvm's fit is
deterministic (no random draw without probability estimates), so the refit is the same
machine; :meth:`PatternSVC.from_state` checks that it is (the same support vectors, dual
coefficients and intercepts as stored) and refuses the model if a different scikit-learn fits
a different one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.svm import SVC
from sklearn.utils.validation import check_is_fitted

from .errors import ModelError

__all__ = ["PatternSVC"]

#: Relative and absolute tolerance of the refit check on the dual coefficients and intercepts
#: (libsvm's own stopping tolerance is 1e-3; the same solver on the same data agrees to
#: rounding).
_REFIT_RTOL, _REFIT_ATOL = 1e-7, 1e-9


class PatternSVC(SVC):
    """:class:`sklearn.svm.SVC` that keeps its training samples, so that it can be stored.

    Takes the parameters of :class:`~sklearn.svm.SVC` and behaves exactly like it.

    Attributes
    ----------
    fit_X_ : ndarray, shape (n_samples, n_features)
        A copy of the samples of the last fit (float64).
    fit_y_ : ndarray, shape (n_samples,)
        Their labels.
    fit_sample_weight_ : ndarray of shape (n_samples,) or None
        The sample weights of the last fit, if any.
    """

    def fit(self, X: Any, y: Any, sample_weight: Any = None) -> PatternSVC:
        """Fit the SVC (:meth:`sklearn.svm.SVC.fit`) and keep a copy of what it was fitted on.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)
        y : array_like, shape (n_samples,)
        sample_weight : array_like of shape (n_samples,), optional

        Returns
        -------
        self
        """
        X = np.array(X, dtype=np.float64)
        y = np.array(y)
        weight = None if sample_weight is None else np.array(sample_weight, dtype=np.float64)
        super().fit(X, y, sample_weight=weight)
        self.fit_X_, self.fit_y_, self.fit_sample_weight_ = X, y, weight
        return self

    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray | None]]:
        """The fitted SVM as data, for :mod:`handlab.models.persist`.

        Returns
        -------
        params : dict
            ``hyper``: the constructor parameters (:meth:`get_params`).
        arrays : dict of str to ndarray or None
            The training samples ``fit_X_``, ``fit_y_``, ``fit_sample_weight_`` (None without
            weights), and, to check the refit, ``classes_``, ``support_``, ``dual_coef_`` and
            ``intercept_``.
        """
        check_is_fitted(self)
        arrays = {k: getattr(self, k) for k in ("fit_X_", "fit_y_", "fit_sample_weight_",
                                                 "classes_", "support_", "dual_coef_",
                                                 "intercept_")}
        return {"hyper": self.get_params()}, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> PatternSVC:
        """Fit the stored SVM again on its training samples and check it is the same machine.

        Parameters
        ----------
        params : dict
            ``hyper``: constructor parameters; ones this scikit-learn does not take are left
            out (the check below still proves the machine is the stored one).
        arrays : dict of str to ndarray
            As :meth:`to_state` gives.

        Raises
        ------
        ModelError
            The refit has other classes or support vectors, or dual coefficients or
            intercepts that differ beyond rounding.
        """
        known = cls().get_params()
        hyper = {k: tuple(v) if isinstance(v, list) else v
                 for k, v in params["hyper"].items() if k in known}
        svm = cls(**hyper).fit(arrays["fit_X_"], arrays["fit_y_"],
                               sample_weight=arrays.get("fit_sample_weight_"))
        if not np.array_equal(svm.classes_, arrays["classes_"]):
            raise ModelError(f"refitting the SVM on its stored samples gave the classes "
                             f"{svm.classes_.tolist()}, stored {arrays['classes_'].tolist()}")
        if not np.array_equal(svm.support_, arrays["support_"]):
            raise ModelError(f"refitting the SVM on its stored samples gave "
                             f"{len(svm.support_)} other support vectors than the "
                             f"{len(arrays['support_'])} stored: this scikit-learn fits another "
                             "machine; fit the model again")
        for key in ("dual_coef_", "intercept_"):
            got, want = getattr(svm, key), arrays[key]
            if got.shape != want.shape or not np.allclose(got, want, rtol=_REFIT_RTOL,
                                                          atol=_REFIT_ATOL):
                diff = (float(np.max(np.abs(got - want))) if got.shape == want.shape
                        else f"shape {got.shape} against {want.shape}")
                raise ModelError(f"refitting the SVM on its stored samples gave other {key} "
                                 f"(largest difference {diff}): this scikit-learn fits another "
                                 "machine; fit the model again")
        return svm
