<scene version="3.0.0">
    <!-- make demo: the Marschner-Lobb signal (generated, 128^3) through a transfer function. -->
    <default name="spp" value="4"/>
    <default name="res" value="512"/>
    <default name="n" value="128"/>
    <integrator type="dvr" id="integrator"/>
    <sensor type="perspective" id="sensor">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="3.2, 2.4, 3.2" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant" id="environment"><rgb name="radiance" value="0.02, 0.02, 0.03"/></emitter>
    <medium type="tfmedium" id="medium">
        <string name="filename" value="marschner-lobb:$n"/>
        <string name="transfer_function" value="tf/marschner_lobb.json"/>
    </medium>
    <shape type="cube" id="volume">
        <bsdf type="null"/>
        <ref name="interior" id="medium"/>
    </shape>
</scene>
