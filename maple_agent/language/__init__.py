"""The bottom layer of words: the object catalog (``catalog``), colour words (``colours``),
the words of referring expressions (``vocabulary``), the one parser of them (``reference``),
how the generator says a form (``phrasing``; held out: ``paraphrase``) and the pretrained
text encoder (``encoder``). It imports no other room but ``errors``."""
