"""Stand-in for tensor2robot's TensorSpecStruct: an ordered mapping with attribute access, all the
official RT-1 network uses of it."""

import collections


class TensorSpecStruct(collections.OrderedDict):
    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name, value):
        self[name] = value
