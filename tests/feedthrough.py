"""Direct feedthrough of a system, by port names, for the tests."""


def feedthroughs(system):
    """The (input, output) port-name pairs with direct feedthrough."""
    return {
        (system.get_input_port(i).get_name(), system.get_output_port(o).get_name())
        for i in range(system.num_input_ports())
        for o in range(system.num_output_ports())
        if system.HasDirectFeedthrough(i, o)
    }
