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

:class:`FoldFits` serves a grid search: one training/test split fitted for many (C, gamma)
pairs, each giving exactly the predictions of ``PatternSVC(C=C, gamma=gamma).fit(X_train,
y_train).predict(X_test)``. It validates and converts the split once and then calls the libsvm
wrapper of scikit-learn (``sklearn.svm._libsvm``) with the arguments :class:`~sklearn.svm.SVC`
passes it, so that the hundreds of small fits of a search do not each pay scikit-learn's
per-call input validation, which takes as long as the fit itself at a few hundred samples. That
wrapper is not public API: the first use in a process fits one small problem both ways and
compares the support vectors, dual coefficients, intercepts and predictions bit for bit; if
they differ, or the wrapper is missing or takes other arguments, :class:`FoldFits` fits through
:class:`PatternSVC` instead (the same numbers, slower) and logs a warning.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.svm import SVC
from sklearn.utils.class_weight import compute_class_weight
from sklearn.utils.validation import check_is_fitted

from .errors import ModelError

__all__ = ["PatternSVC", "FoldFits"]

logger = logging.getLogger(__name__)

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


#: Whether ``sklearn.svm._libsvm`` fits exactly as :class:`~sklearn.svm.SVC` (None: not
#: checked yet in this process), see :func:`_direct_libsvm_agrees`.
_DIRECT_OK: bool | None = None


class FoldFits:
    """One training/test split of a cross-validation, fitted for many (C, gamma) pairs.

    ``FoldFits(X_train, y_train, X_test).predict(C, gamma)`` is, bit for bit,
    ``PatternSVC(kernel="rbf", C=C, gamma=gamma, decision_function_shape="ovo").fit(X_train,
    y_train).predict(X_test)`` (the module notes say how), without repeating the input
    validation and conversion for every pair.

    Parameters
    ----------
    X_train : array (n_train, n_features)
        Training samples; finite (the caller checks: libsvm is given them unchecked).
    y_train : array (n_train,)
        Their labels; at least two distinct ones.
    X_test : array (n_test, n_features)
        Samples to predict.
    """

    def __init__(self, X_train: Any, y_train: Any, X_test: Any) -> None:
        X = np.ascontiguousarray(X_train, dtype=np.float64)
        X_test = np.ascontiguousarray(X_test, dtype=np.float64)
        y = np.asarray(y_train)
        if (X.ndim != 2 or X_test.ndim != 2 or y.ndim != 1 or len(X) != len(y)
                or X.shape[1] != X_test.shape[1]):
            raise ModelError(f"FoldFits: expected X_train (n, k), y_train (n,) and X_test "
                             f"(m, k), but got shapes {X.shape}, {y.shape} and {X_test.shape}")
        self._setup(X, y, X_test)
        if len(self.classes_) < 2:
            raise ModelError(f"FoldFits: y_train must hold at least two classes, but got "
                             f"{self.classes_.tolist()}")
        self._direct = _direct_libsvm_agrees()

    def _setup(self, X: np.ndarray, y: np.ndarray, X_test: np.ndarray) -> None:
        self._X, self._y_train, self._X_test = X, y, X_test
        # what SVC.fit hands libsvm: the index of each label among the sorted classes, and
        # the class weights of class_weight=None
        self.classes_, index = np.unique(y, return_inverse=True)
        self._y = np.asarray(index, dtype=np.float64, order="C")
        self._class_weight = compute_class_weight(None, classes=self.classes_, y=y)

    def predict(self, C: float, gamma: float) -> np.ndarray:
        """Labels of ``X_test`` by the SVM with these ``C`` and ``gamma`` (V^-2), fitted on
        the training samples."""
        svc = PatternSVC(kernel="rbf", C=C, gamma=gamma, decision_function_shape="ovo")
        if not self._direct:
            return svc.fit(self._X, self._y_train).predict(self._X_test)
        index = _direct_predict(svc, self._fit(svc), self._X_test)
        return self.classes_.take(np.asarray(index, dtype=np.intp))

    def _fit(self, svc: SVC) -> tuple:
        """libsvm's fit with the arguments :meth:`sklearn.svm.SVC.fit` passes (C-SVC, dense
        data, no sample weights, no probabilities: the seed only serves those)."""
        from sklearn.svm import _libsvm

        _libsvm.set_verbosity_wrap(int(svc.verbose))
        model = _libsvm.fit(
            self._X, self._y, svm_type=0, sample_weight=np.empty(0),
            class_weight=self._class_weight, kernel=svc.kernel, C=svc.C, nu=svc.nu,
            probability=False, degree=svc.degree, shrinking=svc.shrinking, tol=svc.tol,
            cache_size=svc.cache_size, coef0=svc.coef0, gamma=svc.gamma, epsilon=svc.epsilon,
            max_iter=svc.max_iter, random_seed=0)
        if not (np.isfinite(model[4]).all() and np.isfinite(model[3]).all()):   # as SVC.fit
            raise ModelError("The dual coefficients or intercepts are not finite. The input "
                             "data may contain large values and need to be preprocessed.")
        return model


def _direct_predict(svc: SVC, model: tuple, X: np.ndarray) -> np.ndarray:
    """libsvm's predict with the arguments :meth:`sklearn.svm.SVC.predict` passes: class
    indices (float)."""
    from sklearn.svm import _libsvm

    support, sv, n_support, dual_coef, intercept, prob_a, prob_b = model[:7]
    return _libsvm.predict(X, support, sv, n_support, dual_coef, intercept, prob_a, prob_b,
                           svm_type=0, kernel=svc.kernel, degree=svc.degree, coef0=svc.coef0,
                           gamma=svc.gamma, cache_size=svc.cache_size)


def _direct_libsvm_agrees() -> bool:
    """Once per process: do the direct libsvm calls of :class:`FoldFits` give exactly what
    :class:`~sklearn.svm.SVC` gives (:func:`_compare_direct`)?"""
    global _DIRECT_OK
    if _DIRECT_OK is None:
        _DIRECT_OK = _compare_direct()
        if not _DIRECT_OK:
            logger.warning("this scikit-learn's libsvm wrapper does not fit as SVC does; grid "
                           "searches fit through SVC instead (the same results, slower)")
    return _DIRECT_OK


def _compare_direct(C_gamma: Sequence[tuple[float, float]] = ((4.0, 0.25), (256.0, 4.0))
                    ) -> bool:
    """Fit four overlapping classes both ways for each (C, gamma): the same support vectors,
    dual coefficients, intercepts and predictions, bit for bit?"""
    rng = np.random.default_rng(20120801)
    X = rng.normal(size=(80, 3)) + np.repeat(rng.normal(size=(4, 3)), 20, axis=0)
    y = np.repeat([3, 5, 8, 13], 20)
    X_test = rng.normal(size=(40, 3))
    fold = FoldFits.__new__(FoldFits)
    try:
        fold._setup(X, y, X_test)
        for C, gamma in C_gamma:
            svc = PatternSVC(kernel="rbf", C=C, gamma=gamma, decision_function_shape="ovo")
            model = fold._fit(svc)
            got = fold.classes_.take(np.asarray(_direct_predict(svc, model, X_test),
                                                dtype=np.intp))
            ref = svc.fit(X, y)
            if not (np.array_equal(model[0], ref.support_)
                    and np.array_equal(model[1], ref.support_vectors_)
                    and np.array_equal(model[2], ref.n_support_)
                    and np.array_equal(model[3], ref.dual_coef_)
                    and np.array_equal(model[4], ref.intercept_)
                    and np.array_equal(got, ref.predict(X_test))):
                return False
    except (ImportError, AttributeError, TypeError, ValueError, IndexError) as exc:
        logger.warning("the libsvm wrapper of this scikit-learn cannot be called as SVC calls "
                       "it (%s: %s)", type(exc).__name__, exc)
        return False
    return True
