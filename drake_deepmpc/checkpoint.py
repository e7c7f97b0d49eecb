"""Saving the learned network (hidden layers, K, replay buffer) and starting a
new run from it: data gathered in operation fine-tunes the network."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from drake_deepmpc.systems.adaptive_output_layer import LearningMemory
from drake_deepmpc.systems.feature_trainer import TrainerState
from drake_deepmpc.systems.replay_buffer import BufferContents

#: 3: the network's signature and its state_dict (``state_dict/<name>``, a
#: torch module's names) in place of the flat ``params`` of format 2.
FORMAT_VERSION = 3
_ARRAYS = ("K", "trainer_params", "buffer_states", "buffer_labels")
_STATE_DICT = "state_dict/"


def _systems(controller):
    return controller.layer(), controller.trainer(), controller.buffer()


def network_state(controller, root_context):
    """The learning state of a
    :class:`~drake_deepmpc.controllers.DeepMpcController` at ``root_context``
    (a context of the controller or of a diagram holding it), as arrays: K_t,
    the parameters of φ_j and j of the main loop, the trainer's parameters
    and the replay buffer (what :func:`save_network` writes).

    Args:
        controller: A :class:`~drake_deepmpc.controllers.DeepMpcController`
            (or the hybrid).
        root_context: A context of ``controller`` or of a diagram holding it.
    """
    layer, trainer, buffer = _systems(controller)
    memory = layer.learning_memory(layer.GetMyContextFromRoot(root_context))
    trained = trainer.trainer_state(trainer.GetMyContextFromRoot(root_context))
    contents = buffer.contents(buffer.GetMyContextFromRoot(root_context))
    return {
        "K": memory.K.copy(),
        "params": memory.params.copy(),
        "feature_version": np.array(memory.feature_version),
        "trainer_params": trained.params.copy(),
        "buffer_states": contents.states.copy(),
        "buffer_labels": contents.labels.copy(),
    }


def save_network(path, controller, root_context):
    """Writes :func:`network_state` of ``controller`` at ``root_context`` to
    ``path`` (.npz): the feature map's signature, φ_j as a state_dict
    (``state_dict/<name>``: for a torch network,
    ``module.load_state_dict({k: torch.from_numpy(v) ...})`` takes it), K,
    the trainer's parameters and the replay buffer; returns the path.

    Args:
        path: The file to write.
        controller: A :class:`~drake_deepmpc.controllers.DeepMpcController`
            (or the hybrid).
        root_context: A context of ``controller`` or of a diagram holding it.
    """
    state = network_state(controller, root_context)
    network = controller.layer().network
    arrays = network.state_dict(state.pop("params"))
    np.savez(
        path,
        format_version=FORMAT_VERSION,
        network=np.array(network.signature()),
        **state,
        **{_STATE_DICT + name: value for name, value in arrays.items()},
    )
    return Path(path)


def load_network(path, controller, root_context):
    """Sets the learning state saved by :func:`save_network` into
    ``root_context``, so that a simulation from it starts with the learned
    network and buffer.

    Args:
        path: A file written by :func:`save_network`.
        controller: A :class:`~drake_deepmpc.controllers.DeepMpcController`
            (or the hybrid).
        root_context: A context of ``controller`` or of a diagram holding it.

    Raises:
        ValueError: if the file is missing, truncated or not a network file,
            if it was saved from another network (its signature, or a torch
            network's constant buffers, differ) or if an array's shape does
            not fit ``controller``.
    """
    source = f"network file {str(path)!r}"
    data = _read(path)
    network = controller.layer().network
    saved = str(data.pop("network"))
    if saved != network.signature():
        raise ValueError(
            f"{source} was saved from the network {saved}; this controller's "
            f"is {network.signature()}"
        )
    state_dict = {
        name[len(_STATE_DICT) :]: data.pop(name)
        for name in list(data)
        if name.startswith(_STATE_DICT)
    }
    data["params"] = network.parameters_from_state_dict(state_dict, source)
    set_network_state(controller, root_context, data, source)


def set_network_state(controller, root_context, network, source="network"):
    """Sets a :func:`network_state` (of this run or another) into
    ``root_context``, so that a simulation from it starts with that network
    and buffer.

    Args:
        controller: A :class:`~drake_deepmpc.controllers.DeepMpcController`
            (or the hybrid).
        root_context: A context of ``controller`` or of a diagram holding it.
        network: The arrays of :func:`network_state`.
        source: What the arrays came from, named by an error.

    Raises:
        ValueError: naming ``source``, if an array's shape does not fit
            ``controller``.
    """
    layer, trainer, buffer = _systems(controller)
    p, m = layer.network.num_features, layer.model.num_inputs
    P, n = layer.network.num_parameters, layer.model.num_states
    count = (
        network["buffer_states"].shape[0] if network["buffer_states"].ndim == 2 else -1
    )
    expected = {
        "K": (p, m),
        "params": (P,),
        "trainer_params": (P,),
        "buffer_states": (count, n),
        "buffer_labels": (count, m),
    }
    for name, shape in expected.items():
        if network[name].shape != shape:
            raise ValueError(
                f"{source}: {name} has shape {network[name].shape}; "
                f"this controller expects {shape}"
            )
    if not 0 <= count <= buffer.capacity:
        raise ValueError(
            f"{source}: the buffer holds {count} points; this "
            f"controller's capacity is {buffer.capacity}"
        )
    version = int(network["feature_version"])
    # A K learned under a larger u^a_max (or another projection) is projected
    # onto this controller's set, so that K_0 lies in it as the paper requires.
    K, _ = layer.projection.project(network["K"])
    # Copies: one state may start several runs, whose contexts must not
    # share arrays.
    layer.set_learning_memory(
        layer.GetMyMutableContextFromRoot(root_context),
        LearningMemory(K, network["params"].copy(), version, None),
    )
    trainer.set_trainer_state(
        trainer.GetMyMutableContextFromRoot(root_context),
        TrainerState(
            network["trainer_params"].copy(), version, network["params"].copy()
        ),
    )
    last = network["buffer_states"][-1].copy() if count else None
    buffer.set_contents(
        buffer.GetMyMutableContextFromRoot(root_context),
        BufferContents(
            network["buffer_states"].copy(), network["buffer_labels"].copy(), last
        ),
    )


def _read(path):
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"network file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as archive:
            version = int(archive["format_version"])
            names = ("network", "feature_version", *_ARRAYS)
            names += tuple(n for n in archive.files if n.startswith(_STATE_DICT))
            data = {}
            if version == FORMAT_VERSION:
                data = {name: np.array(archive[name]) for name in names}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as error:
        raise ValueError(
            f"network file {str(path)!r} is truncated or not a network file ({error})"
        ) from error
    except KeyError as error:
        raise ValueError(
            f"network file {str(path)!r} lacks the array {error}; not a network file"
        ) from error
    if version != FORMAT_VERSION:
        raise ValueError(
            f"network file {str(path)!r} has format {version}; this version "
            f"reads format {FORMAT_VERSION}"
        )
    for name in [*_ARRAYS, *(n for n in data if n.startswith(_STATE_DICT))]:
        if not np.all(np.isfinite(data[name])):
            raise ValueError(f"network file {str(path)!r}: {name} is not finite")
    return data
